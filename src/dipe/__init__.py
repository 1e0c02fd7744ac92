"""DiPE: self-supervised learning of depth and ego-motion from monocular video.

The method lives in pure tensor modules named after the paper (``geometry``, ``photometric``,
``masks``, ``objective``); networks in ``models``; datasets in ``data``.
"""

__version__ = "0.1.0"
