# Control commands over a future horizon (the field list of autowarefoundation/autoware_msgs):
# controls[0] applies at control_time, controls[i] time_step_ms * i later; the control_time of
# each element may be ignored.

builtin_interfaces/Time stamp         # when the horizon was made
builtin_interfaces/Time control_time  # when controls[0] applies
float32 time_step_ms                  # ms between consecutive controls
Control[] controls
