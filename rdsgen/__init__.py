"""rdsgen: random-dot stereograms with cyclopean occlusion, written to HDF5.

``generate_frame(RDSParams(...), frame_seed)`` renders one frame; ``rdsgen.io`` writes and
reads data sets; the ``rdsgen`` command (``rdsgen.cli``) does both from the shell.
"""

from rdsgen.config import RDSParams
from rdsgen.frame import FRAME_KEYS, frame_seed, generate_frame

__version__ = "0.1.0"

__all__ = ["FRAME_KEYS", "RDSParams", "__version__", "frame_seed", "generate_frame"]
