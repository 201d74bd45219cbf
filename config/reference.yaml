# Reference publisher node (reference_publisher): the scenario as time-stamped nav_msgs/Path.
# `ros2 run lpv_mpc_av reference --ros-args --params-file config/reference.yaml`; `/**` applies to
# the node this file is given to, whatever its name or namespace (`-r __ns:=/car1`).
/**:
  ros__parameters:
    scenario: u_shape    # ramp | parabola | u_shape | lane_change | path CSV (t,X,Y or X,Y)
    speed: 0.0           # path speed [m/s] for an untimed (X,Y) CSV; 0 = none
    spacing: 0.05        # time between waypoints [s] (the controller's Ts gives identical numbers)
    window: 4.0          # length of each streamed /reference/path window [s]
    rate: 10.0           # windows per second on the node clock (simulated time in lock-step)
    start_time_ns: 0     # node-clock time of the scenario start; 0 = from vehicle/start (the plant's)
    frame_id: ""          # frame of the published paths; '' = map (the node follows no other path)
