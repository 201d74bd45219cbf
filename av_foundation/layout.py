"""The state and input layout of the vehicle model, defined once (no numpy, no numba: the
parameter dataclasses, the bag tools and the reports use it without the model's kernels).

State x = [Vx, Vy, psi, psidot, X, Y]: body-frame longitudinal and lateral velocity at the centre of
gravity [m/s], yaw [rad], yaw rate [rad/s], CG position in the map frame [m].
Input u = [delta, a]: front steering angle [rad], longitudinal acceleration command [m/s^2].
"""
STATE_NAMES = ("Vx", "Vy", "psi", "psidot", "X", "Y")
INPUT_NAMES = ("delta", "a")
VX, VY, PSI, YAW_RATE, X, Y = range(6)
STEER, ACCEL = range(2)
N_STATES, N_INPUTS = len(STATE_NAMES), len(INPUT_NAMES)
