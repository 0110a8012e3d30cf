"""rdsgen: random-dot stereograms with cyclopean occlusion, written to HDF5."""

__version__ = "0.1.0"
