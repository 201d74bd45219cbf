"""Tools: ``build_interfaces`` (install time, standard library only: it runs before the package's
dependencies exist), ``readme_tables`` and ``doc_blocks`` (the documentation's generated tables)."""
