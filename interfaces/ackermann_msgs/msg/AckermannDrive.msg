# Drive command of a car-like vehicle with Ackermann front steering (the field list of
# ros-drivers/ackermann_msgs). The steering angle is that of one virtual wheel at the centre of
# the front axle (bicycle model), positive to the left; it is not the steering-wheel angle.
# Speed, acceleration and jerk are taken at the vehicle's centre of rotation.
# lpv_mpc_av fills the fields as described in docs/commands.md.

float32 steering_angle           # rad
float32 steering_angle_velocity  # rad/s
float32 speed                    # m/s, forward positive
float32 acceleration             # m/s^2
float32 jerk                     # m/s^3
