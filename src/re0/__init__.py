"""re0: zero-shot 3D instance segmentation and open-vocabulary search of indoor scans."""

__version__ = "0.13.1"
