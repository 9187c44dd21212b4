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
