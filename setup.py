"""The optional C extension (suitlink.native._core); everything else is in pyproject.toml.

Where no C compiler exists the build of the extension fails softly (``optional=True``) and the
package installs with its pure-Python core. ``SUITLINK_NO_NATIVE=1`` skips the extension.
"""

import os

from setuptools import Extension, setup

CORE = ["crc32", "cobs", "frame", "messages", "ekf_fixed", "ekf"]

ext = Extension(
    "suitlink.native._core",
    sources=["native/python/_core.c"] + [f"native/src/{m}.c" for m in CORE],
    include_dirs=["native/include"],
    depends=[f"native/include/suitlink/{m}.h" for m in CORE]
    + ["native/src/crc32_table.h", "native/src/ekf_fixed_default.h"],
    # no fused multiply-add: the float filter rounds as the numpy reference does; and no
    # -fwrapv (CPython builds with it): the core has no signed overflow, and wrapping semantics
    # cost the fixed-point filter half its speed
    extra_compile_args=["-O2", "-ffp-contract=off", "-fno-wrapv"],
    optional=True,
)

setup(ext_modules=[] if os.environ.get("SUITLINK_NO_NATIVE") else [ext])
