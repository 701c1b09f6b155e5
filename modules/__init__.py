"""Neural networks as plain, typed ``nn.Module``s (installed as ``adaptive_slam.modules``).

Empty in the first slice: the SAC actor/critics and the shared temporal encoder arrive with the
training issue. Modules here never import Hydra.
"""
