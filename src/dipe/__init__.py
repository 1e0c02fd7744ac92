"""DiPE: self-supervised learning of depth and ego-motion from monocular video.

The method lives in pure tensor modules named after the paper (``geometry``, ``photometric``,
``masks``, ``objective``); networks in ``models``; datasets in ``data``.
"""

__version__ = "0.1.0"


def __getattr__(name: str):
    # Lazy: ``import dipe`` stays light; the estimators pull in torch and the networks on first use.
    if name in ("DepthEstimator", "PoseEstimator"):
        from dipe import inference

        return getattr(inference, name)
    raise AttributeError(f"module 'dipe' has no attribute {name!r}")
