# PSO-tuned weights: ramp, lpv (thesis preset, Np=10, Nc=10, Ts=0.05)
# swarm 50, 30 generations, seed 0: fitness 2.25596e-12, 1100 evaluations in 59.3 s
controller:
  ros__parameters:
    q_diag:
    - 0.0
    - 2.9610591549154153
    - 5.585676830220175
    - 0.0
    - 0.0
    - 40.5031799795125
    r_diag:
    - 1.0
    - 9.978865302991071
