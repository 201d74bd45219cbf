# PSO-tuned weights: parabola, lpv (thesis preset, Np=10, Nc=10, Ts=0.05)
# swarm 50, 30 generations, seed 0: fitness 5.88576, 1500 evaluations in 111.3 s
controller:
  ros__parameters:
    q_diag:
    - 1.0825529109105538
    - 0.14112769216215293
    - 10.0
    - 2.0273700095864022
    - 100.0
    - 16.18335678582671
    r_diag:
    - 0.0
    - 0.0
