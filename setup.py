"""Builds the two optional C accelerators of the 200 Hz message path; everything else is in pyproject.toml.

- ``schemas._fastcodec``: compiled fast path of schemas.codec (same bytes, Python path as reference);
- ``teleop._inbox``: the inbox's receive path (the zenoh callback itself): decode, sequence-ordered
  one-slot handoff and counters in one GIL-atomic C call, no lock.

``optional=True``: without a C compiler the install still succeeds and both fall back to their Python
implementations (slower, same behaviour); ``schemas.FAST_CODEC`` and ``teleop.inbox.RECEIVER`` say which runs.
"""

from setuptools import Extension, setup

_C = {"optional": True}
setup(ext_modules=[Extension("schemas._fastcodec", ["schemas/_fastcodec.c"], **_C),
                   Extension("teleop._inbox", ["teleop/_inbox.c"], **_C)])
