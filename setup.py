"""Build of the optional native kernels; everything else is in setup.cfg.

``sb3_satgraph.policies._native`` holds fused kernels of the policy's last two layers and
of PPO's minibatch assembly (``sb3_satgraph/policies/_native.c``, registered as
``torch.library`` ops by ``sb3_satgraph/policies/native.py``; see ``docs/design.md``,
"Policy: one function, a fast path", "Native kernels"). It needs
an x86-64 CPU with AVX2 and FMA, a C compiler with OpenMP, and the Python headers. Where
any of these is missing the build skips it (``optional=True``) and the package runs its
PyTorch path, which computes the same function.
"""

import platform

from setuptools import Extension, setup

extensions = []
if platform.machine().lower() in {"x86_64", "amd64"} and platform.system() != "Windows":
    extensions.append(
        Extension(
            "sb3_satgraph.policies._native",
            sources=["sb3_satgraph/policies/_native.c"],
            extra_compile_args=["-O3", "-mavx2", "-mfma", "-fopenmp", "-std=c11"],
            extra_link_args=["-fopenmp"],
            optional=True,
        )
    )

setup(ext_modules=extensions)
