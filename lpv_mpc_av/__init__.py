"""lpv_mpc_av: the application layer (closed loop, tuning, analysis and reports, bags, the command
line and ``lpv-mpc run``), on top of the role packages and :mod:`av_foundation`."""
import av_foundation  # noqa: F401  (thread-pool settings before numpy)

__version__ = av_foundation.__version__
