"""meshedup: learnt error correction in 3D reconstructions (Tanner et al., "Meshed Up")."""

__version__ = "0.1.0"
