"""Install-time tools (standard library only: they run before the package's dependencies exist)."""
