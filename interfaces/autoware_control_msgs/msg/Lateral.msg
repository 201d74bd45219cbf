# Lateral part of an Autoware control command (the field list of autowarefoundation/autoware_msgs).
# Angles are those of one virtual steering tyre (bicycle model), positive to the left when
# driving forward.

builtin_interfaces/Time stamp         # when the command was made
builtin_interfaces/Time control_time  # optional: when the angle should be reached
float32 steering_tire_angle           # rad
float32 steering_tire_rotation_rate   # rad/s
bool is_defined_steering_tire_rotation_rate  # true when steering_tire_rotation_rate is filled in
