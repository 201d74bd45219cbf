# Longitudinal part of an Autoware control command (the field list of
# autowarefoundation/autoware_msgs), along the x axis of base_link, positive forward.

builtin_interfaces/Time stamp         # when the command was made
builtin_interfaces/Time control_time  # optional: when the velocity should be reached
float32 velocity                      # m/s
float32 acceleration                  # m/s^2
float32 jerk                          # m/s^3
bool is_defined_acceleration          # true when acceleration is filled in
bool is_defined_jerk                  # true when jerk is filled in
