# Robust PSO weights (the ensemble's optimum) for the shipped controller (config/controller.yaml: lpv,
# Np = 30, Nc = 15, Ts = 0.05 s, the thesis's SUV as its model), tuned on a plant ensemble it does not
# know; select with `--weights robust`. Most tolerant of all shipped weights; on the nominal plant the
# lane change costs 0.28 m (the thesis's ramp weights, --weights ramp: 0.10 m): docs/tuning.md.
# The shipped default (config/controller.yaml): these values rounded to 4 decimals, as here.
# Made with (2 workers, 6 min on a loaded 2-core machine):
#   lpv-mpc tune --scenario ramp,lane_change --preset default --duration 14 --swarm 12 --generations 10 --seed 0
#     --workers 2 --initial preset --initial <preset with r_delta 1000> --initial <previous robust with r_delta 1000>
#     --bounds r_delta=0..3000 --crosstrack-weight 10 --steering-rate-weight 50 --plants "linear;cr-st:1,2;cr-std:3;cr-mb:2;cr-std:1,friction=0.6..1.0,samples=1;linear:mass=0.8..1.2,cornering=0.8..1.2,servo_tau=0..0.1,delay=0..0.1,samples=2;seed=1"
# robust fitness 44.147 (the thesis's ramp weights, the previous default: 1162.6)
controller:
  ros__parameters:
    q_diag:
    - 11.0021
    - 7.264
    - 6.4252
    - 8.4641
    - 32.9885
    - 35.6077
    r_diag:
    - 3000.0
    - 7.5608
