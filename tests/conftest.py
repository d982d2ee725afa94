import pytest
import torch


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(2)
    yield


@pytest.fixture(autouse=True, scope="session")
def _mujoco_warnings_as_python_warnings():
    """gymnasium's MuJoCo envs (built by the tests that compare with them) compile models whose warnings
    MuJoCo would append to a MUJOCO_LOG.TXT in the working directory: route them to Python warnings."""
    import warnings

    try:
        import mujoco
    except ImportError:  # pragma: no cover
        yield
        return
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda msg: warnings.warn(f"MuJoCo: {msg}", RuntimeWarning))
    yield
    mujoco.set_mju_user_warning(previous)
