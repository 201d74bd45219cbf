"""reference_publisher: the reference node, which streams a scenario as time-stamped waypoints.
Imports only :mod:`av_foundation`."""
import av_foundation  # noqa: F401  (thread-pool settings before numpy)
