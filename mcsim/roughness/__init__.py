"""Runway roughness: the FFT sampler of Gaussian traces from a PSD (homogeneous or modulated)
and the profile files and figures of ``mcsim profiles``."""
