"""wavejax: a GPU-batched, differentiable JAX simulator for fleets of boats on a Gerstner sea.

It re-creates, as one pure functional program, a Unity game's probe-based buoyancy and wave
system: Gerstner water sampling, probe buoyancy with drags and slamming, the wave push pipeline,
force filters and appliers, boat dynamics, player and NPC drivers, the wave amplitude manager and
crossfade tweener, and boat LOD. See README.md and docs/.
"""

__version__ = "0.1.0"
