"""The physical model, defined once: the wing and runway modal analyses, the truncated runway
modes' residual compliance and its pole pairs, the coupled aircraft-runway system and its output
channels. Both the simulator and :mod:`mcsim.analytic` consume it."""
