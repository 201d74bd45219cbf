# PSO-tuned weights: u_shape, lpv (thesis preset, Np=10, Nc=10, Ts=0.05)
# swarm 50, 30 generations, seed 0: fitness 12.1405, 1500 evaluations in 257.3 s
controller:
  ros__parameters:
    q_diag:
    - 2.165359535585822
    - 1.30317249544238
    - 7.526397024770824
    - 6.97747985679594
    - 95.45377469508281
    - 96.06026067233832
    r_diag:
    - 0.20529243473154743
    - 0.0007526975837891794
