# PSO-tuned weights: u_shape, lpv (thesis preset, Np=10, Nc=10, Ts=0.05)
# swarm 50, 30 generations, seed 0: fitness 12.1409, 1500 evaluations in 252.7 s
controller:
  ros__parameters:
    q_diag:
    - 2.662159501341845
    - 1.2912263777110697
    - 5.94839003031289
    - 5.909669012270094
    - 95.19648474683127
    - 94.07286553398518
    r_diag:
    - 0.12755180834924024
    - 0.379281692080177
