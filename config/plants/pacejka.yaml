# Plant "pacejka": the same bicycle (config/plant.yaml's mass, inertia, geometry) with Pacejka
# "magic formula" lateral tyres Fy = D sin(C atan(B alpha - E (B alpha - atan(B alpha)))),
# D = friction * static axle load; B = 0 means B = cornering stiffness / (C D), so small slip angles
# give exactly the linear plant's forces and only saturation differs. Defaults: Pacejka's typical
# dry-tarmac C and E; `--plant-params dry|wet|snow|ice` selects friction, C, E of that table.
plant:
  ros__parameters:
    model: pacejka
    friction: 1.0
    pacejka_c: 1.9
    pacejka_e: 0.97
    pacejka_b_front: 0.0
    pacejka_b_rear: 0.0
    servo_tau: 0.0
    servo_rate: 0.0
    delay: 0.0
    substeps: 0
