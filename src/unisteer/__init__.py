"""unisteer: human-guided noise-space adaptation of frozen flow-matching robot policies.

The pretrained flow policy is frozen as a generator ``a = G(s, z)``; a light noise actor
``psi(z | s)`` chooses the initial noise and is trained by noise-space RL (SAC, as in DSRL) and by
human corrections inverted into noise targets through the decoder's Euler steps (UniSteer).
"""

__version__ = "0.1.0"
