# PSO-tuned weights: parabola, lpv (thesis preset, Np=10, Nc=10, Ts=0.05)
# swarm 50, 30 generations, seed 0: fitness 5.88645, 1500 evaluations in 129.7 s
controller:
  ros__parameters:
    q_diag:
    - 0.0
    - 0.22492026766530132
    - 7.163890130227788
    - 0.455106402403592
    - 93.70206248268244
    - 27.197122071216597
    r_diag:
    - 0.0
    - 0.031614771479793
