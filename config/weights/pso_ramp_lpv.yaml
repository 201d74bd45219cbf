# PSO-tuned weights: ramp, lpv (thesis preset, Np=10, Nc=10, Ts=0.05)
# swarm 50, 30 generations, seed 0: fitness 2.2502e-12, 1100 evaluations in 58.6 s
controller:
  ros__parameters:
    q_diag:
    - 0.11002055332138579
    - 1.2672693493811416
    - 10.0
    - 2.6131852772981627
    - 0.0
    - 31.427885737861796
    r_diag:
    - 0.9582468593179363
    - 3.613034995563286
