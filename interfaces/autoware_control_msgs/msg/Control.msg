# Autoware control command: one lateral and one longitudinal part (the field list of
# autowarefoundation/autoware_msgs). control_time, when set, is the time the commanded state
# should be reached and overrides the parts' own control_time.

builtin_interfaces/Time stamp         # when the command was made
builtin_interfaces/Time control_time  # optional
Lateral lateral
Longitudinal longitudinal
