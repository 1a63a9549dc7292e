"""Occlusion-aware trajectory planning (OA-VAT Sec. 3.3).

Modules, one job each:
- ``geometry``: body/world transforms and polyline resampling (pure numpy).
- ``camera``: pinhole model of the 160x120, 82.6 deg diagonal-FOV camera; box back-projection.
- ``model``: conditional 1-D temporal U-Net (FiLM) + image/box encoders; DDPM/DDIM.
- ``checkpoint``: save/load of model weights and a JSON config.
- ``planner``: ``DiffusionPlanner`` and the ``StraightLinePlanner`` baseline, both returning ``Path``.
- ``follower``: pure-pursuit ``PathFollower`` turning a body-frame path into velocity actions.

Heavy imports (torch, diffusers) happen only in ``model``/``checkpoint``/``planner``.
"""
