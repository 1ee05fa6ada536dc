"""``mbrl_gym.data`` loads its names on first use: a loader, a model or a planner does not pull in SB3."""

import subprocess
import sys

import pytest

import mbrl_gym.data


def _modules_after(code: str) -> set[str]:
    probe = f"import sys\n{code}\nprint(' '.join(sorted(m.split('.')[0] for m in sys.modules)))"
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True)
    return set(result.stdout.split())


def test_loading_episodes_models_and_planning_do_not_import_stable_baselines3():
    loaded = _modules_after(
        "from mbrl_gym.data import load_episodes, WindowSet\nimport mbrl_gym.models, mbrl_gym.planning"
    )
    assert "stable_baselines3" not in loaded and "mbrl_gym" in loaded
    assert "stable_baselines3" in _modules_after("from mbrl_gym.data import collect")


def test_every_exported_name_resolves_and_unknown_names_raise():
    for name in mbrl_gym.data.__all__:
        assert getattr(mbrl_gym.data, name) is not None
    assert set(mbrl_gym.data.__all__) == set(mbrl_gym.data._EXPORTS) and set(mbrl_gym.data.__all__) <= set(
        dir(mbrl_gym.data)
    )
    with pytest.raises(AttributeError, match="no attribute 'colect'"):
        mbrl_gym.data.colect  # noqa: B018
