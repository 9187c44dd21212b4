# Choose the GL backend before anything imports mujoco (mujoco reads MUJOCO_GL at import).
from nomj.render import RenderBackendError, select_gl_backend

try:
    GL_BACKEND = select_gl_backend()
except RenderBackendError as exc:  # rendering tests skip; everything else runs
    GL_BACKEND = None
    GL_ERROR = str(exc)

import numpy as np
import pytest
import torch


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(autouse=True)
def _float64_and_seed():
    torch.manual_seed(0)
    yield


@pytest.fixture
def gl_backend():
    if GL_BACKEND is None:
        pytest.skip(f"no headless GL backend: {GL_ERROR}")
    return GL_BACKEND


#: float32's unit roundoff
F32_EPS = float(np.finfo(np.float32).eps)


def assert_float32_close(actual, desired, ops: int = 256, scale: float | None = None):
    """Two float32 computations of the same result (batched against batch-1, traced against eager,
    numpy against torch) agree within ``ops · eps · scale``: each of the ``ops`` sequential roundings
    on the way can move the result by up to one unit roundoff of its magnitude, and the order of
    the reductions differs between the two (the BLAS kernel chosen depends on the batch shape and
    the CPU). ``ops`` = 256 bounds a forward pass of a few layers of width 64–300 (the shipped
    operators) plus the Euler rollout over it; ``scale`` is the magnitude the roundings act on (default:
    the largest of ``desired``, at least 1; a result derived by amplifying another, e.g. controls as
    state differences x N / T, takes the amplified scale)."""
    desired = np.asarray(desired, dtype=float)
    if scale is None:
        scale = max(float(np.abs(desired).max(initial=0.0)), 1.0)
    np.testing.assert_allclose(np.asarray(actual, dtype=float), desired, rtol=0, atol=ops * F32_EPS * scale)
