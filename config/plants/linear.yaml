# Plant "linear": the controller's own model, the dynamic bicycle with linear tyres (thesis Table 3.1
# parameters from config/plant.yaml). Without servo and delay it is integrated by the compiled RK4
# of lpv_mpc_controller/model.py (bit-identical to the ROS plant node). Load with
# `--plant linear --plant-params FILE` or the plant node's plant_model / plant_params.
plant:
  ros__parameters:
    model: linear
    servo_tau: 0.0      # [s] steering servo time constant (0 = the steering angle is the command)
    servo_rate: 0.0     # [rad/s] servo rate limit (0 = none; needs servo_tau > 0)
    delay: 0.0          # [s] actuation delay
    substeps: 0         # RK4 substeps per step (0 = the caller's: 4, as config/plant.yaml)
