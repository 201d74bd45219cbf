# Plant simulator node (av_plant_sim): vehicle parameters (thesis Table 3.1) and integration.
# `ros2 run lpv_mpc_av plant --ros-args --params-file config/plant.yaml`; `/**` applies to the node
# this file is given to, whatever its name or namespace (`-r __ns:=/car1`).
/**:
  ros__parameters:
    mass: 1575.0
    inertia_z: 2875.0
    cornering_front: 19000.0
    cornering_rear: 33000.0
    lf: 1.2
    lr: 1.4
    mu: 0.02
    g: 9.81
    substeps: 4                # RK4 substeps per control period: < 1e-7 m integration error (test_models)
    # message type it takes on control/command: joint_state | ackermann | autoware (docs/commands.md)
    command_type: joint_state
    plant_model: linear        # linear | pacejka | cr-st | cr-std | cr-mb (docs/plants.md)
    plant_params: ""           # a YAML file, a CommonRoad set 1|2|3 or a Pacejka surface ('' = config/plants/<plant_model>.yaml)
