"""Cases: validated configuration (dataclasses loaded from TOML on top of built-in cases), the
roughness PSD models, the mean profile, the motion, the output grid, and which analytical method
applies to a case."""
