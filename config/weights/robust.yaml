# Robust PSO weights (the ensemble's optimum) for the shipped controller (config/controller.yaml: lpv,
# Np = 30, Nc = 15, Ts = 0.05 s, the thesis's SUV as its model), tuned on a plant ensemble it does not
# know; select with `--weights robust`. Most tolerant of all shipped weights; on the nominal plant the
# lane change costs 0.28 m (config/controller.yaml's weights: 0.12 m): docs/tuning.md.
# Made with (2 workers, 6 min on a loaded 2-core machine):
#   lpv-mpc tune --scenario ramp,lane_change --preset default --duration 14 --swarm 12 --generations 10 --seed 0
#     --workers 2 --initial preset --initial <preset with r_delta 1000> --initial <previous robust with r_delta 1000>
#     --bounds r_delta=0..3000 --crosstrack-weight 10 --steering-rate-weight 50 --plants "linear;cr-st:1,2;cr-std:3;cr-mb:2;cr-std:1,friction=0.6..1.0,samples=1;linear:mass=0.8..1.2,cornering=0.8..1.2,servo_tau=0..0.1,delay=0..0.1,samples=2;seed=1"
# robust fitness 44.147 (config/controller.yaml's previous weights, r_delta 0.297: 1162.6)
controller:
  ros__parameters:
    q_diag:
    - 11.002085076023059
    - 7.26401636046223
    - 6.425235389027343
    - 8.4640623240506
    - 32.98853927138455
    - 35.607740134857885
    r_diag:
    - 3000.0
    - 7.560814252601729
