"""lpv_mpc_controller: the LPV-MPC controller (MPC, horizon reference, path following, delay
compensation, odometry) and its ROS node. Imports only :mod:`av_foundation`."""
import av_foundation  # noqa: F401  (thread-pool settings before numpy)
