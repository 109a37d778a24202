"""gdm_ros: imagine a 3D point-cloud map around a driven path with a group diffusion model."""

__version__ = '0.1.0'
