"""kneebrace: simulation and control of a soft robotic knee brace for ACL-deficient knees.

A Python rebuild of J. Jansen (2021), *Control of Soft Robotic Knee Brace Treating ACL Lesion
Using Iterative Learning* (MSc thesis, University of Twente). Conventions: see
:mod:`kneebrace.conventions`.
"""

from kneebrace.version import __version__

__all__ = ["__version__"]
