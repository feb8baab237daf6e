"""Pure numeric algorithms (numpy, scipy, OpenCV): arrays in, dataclass results out; no I/O."""
