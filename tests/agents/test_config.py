"""AgentConfig: the task's Table 1 settings filled in, and options that need something of the task."""

import pytest

from mbrl_gym.agents import AgentConfig
from mbrl_gym.envs.task_spec import get_task_spec

TASK = "cartpole-swingup"


def test_clip_position_limits_fills_the_model_from_the_task_and_needs_a_limited_joint():
    assert AgentConfig(task=TASK).resolved().model.position_limits == ()
    assert "clip_position_limits" not in AgentConfig(task=TASK).to_dict()  # older agent folders still resume
    config = AgentConfig(task=TASK, clip_position_limits=True).resolved()
    assert config.model.position_limits == get_task_spec(TASK).position_limits == ((0, -1.8, 1.8),)
    with pytest.raises(ValueError, match="walker-walk observes no limited joint's position to clip"):
        AgentConfig(task="walker-walk", clip_position_limits=True)


def test_project_unit_pairs_fills_the_model_from_the_task_and_needs_a_pair():
    plain = AgentConfig(task=TASK)
    assert plain.resolved().model.unit_pairs == () and "project_unit_pairs" not in plain.to_dict()
    config = AgentConfig(task=TASK, project_unit_pairs=True).resolved()
    assert config.model.unit_pairs == get_task_spec(TASK).unit_pairs == ((1, 2),)
    with pytest.raises(ValueError, match="reacher-hard observes no angle as a \\(cosine, sine\\) pair"):
        AgentConfig(task="reacher-hard", project_unit_pairs=True)
