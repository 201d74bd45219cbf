"""av_plant_sim: the simulated vehicles (the bicycle models, Pacejka, CommonRoad, servo and delay)
and the plant node. Imports only :mod:`av_foundation`."""
import av_foundation  # noqa: F401  (thread-pool settings before numpy)
