# Robust PSO weights for the shipped controller (config/controller.yaml: lpv, Np = 30, Nc = 15, Ts = 0.05 s,
# the thesis's SUV as its model), tuned on a plant ensemble it does not know; select with `--weights robust`.
# Tuned for today's controller (no servo or disturbance model in the prediction): re-tune after changing it.
# Made with (2 workers, 36 min wall on a loaded 2-core machine; docs/tuning.md has the figures):
#   lpv-mpc tune --scenario ramp,lane_change --preset default --duration 14 --swarm 12 --generations 10 --seed 0
#     --workers 2 --initial preset --plants "linear;cr-st:2;cr-std:1,friction=0.6..1.0,samples=1;linear:mass=0.8..1.2,cornering=0.8..1.2,servo_tau=0..0.1,delay=0..0.1,samples=3;seed=1"
# robust fitness 14.316 (config/controller.yaml's weights: 259.091); per scenario mean + 1 x worst over the 6 plants
controller:
  ros__parameters:
    q_diag:
    - 13.333283435230946
    - 8.935743013356849
    - 8.936865454867636
    - 10.0
    - 33.90713258295065
    - 5.535765845907152
    r_diag:
    - 0.2954364151561695
    - 2.066141495853745
