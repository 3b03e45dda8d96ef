"""Builds the two optional C accelerators of the 200 Hz message path; everything else is in pyproject.toml.

- ``schemas._fastcodec``: compiled fast path of schemas.codec (same bytes, Python path as reference);
- ``teleop._slot``: lock-free (GIL-atomic) one-slot handoff of teleop.inbox.

``optional=True``: without a C compiler the install still succeeds and both fall back to their Python
implementations (slower, same behaviour); ``schemas.FAST_CODEC`` and ``teleop.inbox.SLOT`` say which runs.
"""

from setuptools import Extension, setup

_C = {"optional": True, "extra_compile_args": ["-O2", "-std=c11"]}
setup(ext_modules=[Extension("schemas._fastcodec", ["schemas/_fastcodec.c"], **_C),
                   Extension("teleop._slot", ["teleop/_slot.c"], **_C)])
