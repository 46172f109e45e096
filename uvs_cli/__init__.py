"""uvs: the robust adaptive uncalibrated visual servo controller of Hu, MacKunis, Gans and Dixon, replayed offline over image logs."""

__version__ = "0.1.0"
