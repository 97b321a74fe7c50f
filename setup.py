"""Build of the optional native kernels; everything else is in setup.cfg.

``sb3_satgraph.world._kernels`` holds the observation channels' arithmetic
(``sb3_satgraph/world/_kernels.c``, loaded by ``sb3_satgraph/world/kernels.py``): plain C
for any CPU; where it cannot be built the numpy path runs, which gives the same numbers.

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

# The observation channels' kernels (sb3_satgraph/world/_kernels.c, loaded by
# sb3_satgraph/world/kernels.py) compute the numpy path's numbers bit for bit, so they are
# compiled for any CPU and without FMA contraction or fast-math.
extensions.append(
    Extension(
        "sb3_satgraph.world._kernels",
        sources=["sb3_satgraph/world/_kernels.c"],
        extra_compile_args=["-O3", "-std=c11", "-ffp-contract=off", "-fno-fast-math"]
        if platform.system() != "Windows"
        else ["/O2", "/fp:precise"],
        libraries=["m"] if platform.system() != "Windows" else [],
        optional=True,
    )
)

setup(ext_modules=extensions)
