"""The exit codes of every executable of the package (nodes, `lpv-mpc` commands): one meaning each."""
EXIT_OK = 0
EXIT_RUNTIME = 1      # an unexpected error at run time (the log says which)
EXIT_CONFIG = 2       # bad parameters or arguments: refused before any work
EXIT_RUN_FAILED = 3   # the run failed: the plant diverged or left the model's domain (the log says why)
