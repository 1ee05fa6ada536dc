"""Distillation into an SB3 TD3 actor, against teachers whose actions are known in closed form."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import TD3

from mbrl_gym.agents.distill import DistillConfig, distill, time_predict
from mbrl_gym.planning import planner_preset, true_model_policy

# A cheap schedule: 0.5 s episodes (50 steps at cartpole's 0.01 s), two DAgger iterations.
FAST = DistillConfig(iterations=2, bc_episodes=2, epochs=40, eval_episodes=1, timing_observations=0, candidates=1)


def make_env(seconds: float = 0.5) -> gym.Env:
    return gym.make("mbrl_gym/cartpole-swingup-v0", time_limit_s=seconds)


class LinearTeacher:
    """u = clip(offset + scale * K x) in the env's units: a feedback law whose action at any state is known."""

    K = np.array([[0.3, -0.2, 0.5, 0.1, -0.05]])

    def __init__(self, offset: float = 0.0, scale: float = 1.0, low: float = -1.0, high: float = 1.0):
        self.offset, self.scale, self.low, self.high = offset, scale, low, high
        self.calls = 0
        self.starts: list[int] = []

    def action(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float64).reshape(-1, 5)
        return np.clip(self.offset + self.scale * x @ self.K.T, self.low, self.high).astype(np.float32)

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        if episode_start is not None and np.any(episode_start):
            self.starts.append(self.calls)
        self.calls += 1
        return self.action(obs)[0], state


class FailingTeacher(LinearTeacher):
    """The linear teacher, killed (an exception, as a SIGKILL would stop it) at its ``fail_at``-th call."""

    def __init__(self, fail_at: int):
        super().__init__()
        self.fail_at = fail_at

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        if self.calls == self.fail_at:
            raise KeyboardInterrupt("killed mid-iteration")
        return super().predict(obs, state, episode_start, deterministic)


def teacher_states(teacher: LinearTeacher, env: gym.Env, seed: int) -> np.ndarray:
    """The observations of one episode the teacher drives from ``reset(seed)``."""
    obs, _ = env.reset(seed=seed)
    states, done = [obs], False
    while not done:
        obs, _, terminated, truncated, _ = env.step(teacher.action(obs)[0])
        states.append(obs)
        done = terminated or truncated
    return np.stack(states[:-1])


def actor_parameters(model: TD3) -> list[torch.Tensor]:
    return [p.detach().clone() for p in model.actor.parameters()]


def test_the_student_reproduces_the_teacher_in_asymmetric_action_bounds():
    # Bounds [0, 4] make SB3's scaling (tanh output [-1, 1] -> [low, high]) matter: a student trained on the
    # env's units, or unscaled the wrong way, misses the teacher by about 2.
    env = gym.wrappers.RescaleAction(
        make_env(), min_action=np.zeros(1, np.float32), max_action=np.full(1, 4, np.float32)
    )
    teacher = LinearTeacher(offset=2.0, scale=2.0, low=0.0, high=4.0)
    result = distill(teacher, env, FAST, progress=False)
    # Held-out states: an episode of the teacher from a seed no collected episode used, against the closed form.
    held_out = teacher_states(teacher, env, seed=12345)
    predicted, _ = result.model.predict(held_out, deterministic=True)
    rms = float(np.sqrt(np.mean((predicted - teacher.action(held_out)) ** 2)))
    assert rms < 0.02 * 4.0, rms  # within 2% of the action range
    assert np.all((predicted >= 0.0) & (predicted <= 4.0))
    # The training data are the closed form's actions at the visited states.
    np.testing.assert_allclose(result.actions, teacher.action(result.observations), atol=1e-6)
    assert result.history[-1]["bc_loss"] < 1e-3
    # With the teacher alone in iteration 0 the summary carries its score; each step asked it once.
    assert result.summary["teacher_score"] == pytest.approx(np.mean(result.history[0]["collected_scores"]))
    assert teacher.calls == 50 * (FAST.bc_episodes + FAST.iterations * FAST.episodes_per_iteration)
    assert teacher.starts == [0, 50, 100, 150]  # episode_start at every episode's first step, and only there


def test_dagger_labels_the_states_the_student_visited(tmp_path):
    # An undertrained student (1 epoch) drifts far from the teacher; beta0 = 0: iteration 1 is the student alone.
    config = FAST.replace(iterations=1, epochs=1, beta0=0.0)
    teacher = LinearTeacher()
    env = make_env()
    result = distill(teacher, env, config, out_dir=tmp_path, progress=False)
    first = TD3.load(tmp_path / "iterations" / "000" / "student.zip")
    with np.load(tmp_path / "iterations" / "001" / "data.npz") as stored:
        labelled, labels = stored["observations"], stored["actions"]
    # Replay the iteration-0 student alone from the collection's reset seed: its trajectory is the labelled one.
    obs, _ = env.reset(seed=config.episode_seed(1, 0))
    replay, done = [], False
    while not done:
        replay.append(obs)
        action, _ = first.predict(obs, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
    np.testing.assert_array_equal(labelled, np.stack(replay))
    np.testing.assert_allclose(labels, teacher.action(labelled), atol=1e-6)
    # They are not the teacher's own states from that seed: the data grew with the student's.
    assert np.abs(labelled - teacher_states(teacher, env, config.episode_seed(1, 0))).max() > 0.05
    sizes = [row["dataset_size"] for row in result.history]
    assert sizes == [100, 150] and len(result.observations) == 150
    np.testing.assert_array_equal(result.observations[100:], labelled)
    assert result.history[1]["on_policy_action_mse"] > 0


def test_beta_mixes_teacher_and_student_actions_per_step(tmp_path):
    # beta0 = 1 keeps the teacher in charge: iteration 1 then follows the teacher's own trajectory exactly.
    teacher = LinearTeacher()
    env = make_env()
    distill(teacher, env, FAST.replace(iterations=1, epochs=1, beta0=1.0), out_dir=tmp_path, progress=False)
    with np.load(tmp_path / "iterations" / "001" / "data.npz") as stored:
        np.testing.assert_array_equal(stored["observations"], teacher_states(teacher, env, FAST.episode_seed(1, 0)))
    assert FAST.replace(beta0=0.5, beta_decay=0.5).beta(3) == 0.125 and FAST.beta(0) == 1.0


def test_a_fresh_td3_load_acts_without_mbrl_gym(tmp_path):
    result = distill(LinearTeacher(), make_env(), FAST.replace(iterations=0), out_dir=tmp_path, progress=False)
    observations = result.observations[:20]
    expected, _ = result.model.predict(observations, deterministic=True)
    loaded = TD3.load(result.path)
    np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], expected)
    for obs in observations:  # one observation per call, as an env loop asks (its own matmul, so compared alone)
        np.testing.assert_array_equal(
            loaded.predict(obs, deterministic=True)[0], result.model.predict(obs, deterministic=True)[0]
        )
    # In a new process that imports only SB3: no planner, no mbrl_gym module behind the saved policy.
    np.save(tmp_path / "obs.npy", observations)
    code = (
        "import sys, numpy as np; from stable_baselines3 import TD3; "
        f"m = TD3.load({str(result.path)!r}); a = m.predict(np.load({str(tmp_path / 'obs.npy')!r}), "
        "deterministic=True)[0]; "
        "assert not any(k.startswith('mbrl_gym') for k in sys.modules); print(a.tolist())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    np.testing.assert_array_equal(np.asarray(json.loads(out.stdout.strip().splitlines()[-1]), np.float32), expected)


def test_resume_after_an_interrupted_iteration_matches_an_uninterrupted_run(tmp_path):
    env = make_env()
    config = FAST.replace(candidates=2)  # the candidates' fits and ranking repeat too
    whole = distill(LinearTeacher(), env, config, out_dir=tmp_path / "whole", progress=False)
    # Killed in iteration 2 (steps 0-99: iteration 0, 100-149: iteration 1), after iterations 0 and 1 finished.
    with pytest.raises(KeyboardInterrupt):
        distill(FailingTeacher(fail_at=170), env, config, out_dir=tmp_path / "cut", progress=False)
    progress = json.loads((tmp_path / "cut" / "progress.json").read_text())
    assert [row["iteration"] for row in progress["iterations"]] == [0, 1]
    assert not (tmp_path / "cut" / "iterations" / "002").exists()
    teacher = LinearTeacher()
    resumed = distill(teacher, env, config, out_dir=tmp_path / "cut", progress=False)
    assert teacher.calls == 50  # only iteration 2 was collected again
    for a, b in zip(actor_parameters(whole.model), actor_parameters(resumed.model), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    np.testing.assert_array_equal(whole.observations, resumed.observations)
    assert [r["student_score"] for r in resumed.history] == [r["student_score"] for r in whole.history]
    # A finished folder returns its student at once; a summary left behind by a kill is rewritten from the records.
    (tmp_path / "cut" / "summary.json").write_text(json.dumps({"iterations": 2}))
    again = LinearTeacher()
    distill(again, env, config, out_dir=tmp_path / "cut", progress=False)
    assert again.calls == 0
    summary = json.loads((tmp_path / "cut" / "summary.json").read_text())
    assert summary["iterations"] == 3 and summary["student_score"] == [r["student_score"] for r in whole.history]


def test_a_rerun_with_another_config_is_refused(tmp_path):
    env = make_env()
    distill(LinearTeacher(), env, FAST.replace(iterations=0), out_dir=tmp_path, progress=False)
    with pytest.raises(ValueError, match=r"config\.epochs: 40 -> 7"):
        distill(LinearTeacher(), env, FAST.replace(iterations=0, epochs=7), out_dir=tmp_path, progress=False)


def test_initial_data_replace_the_bc_episodes():
    teacher = LinearTeacher()
    env = make_env()
    states = np.concatenate([teacher_states(teacher, env, seed) for seed in (50, 51)])
    result = distill(teacher, env, FAST.replace(iterations=1), initial=(states, teacher.action(states)), progress=False)
    assert teacher.calls == 50  # only the DAgger episode asked the teacher
    assert [row["dataset_size"] for row in result.history] == [100, 150]
    np.testing.assert_array_equal(result.observations[:100], states)
    assert "teacher_score" not in result.summary


def bad_initial_cases():
    teacher = LinearTeacher()
    states = teacher_states(teacher, make_env(), seed=3)
    actions = teacher.action(states)
    nan_actions = actions.copy()
    nan_actions[7] = np.nan
    return [
        ((states[:, :4], actions), r"initial observations must have shape \[N, 5\]"),
        ((states, actions[:-1]), r"50 observations but 49 actions"),
        ((states, actions[:, 0]), r"initial actions must have shape \[N, 1\]"),
        ((states, nan_actions), r"initial actions hold NaN or inf in 1 row\(s\), first row 7"),
        ((states, actions + 5.0), r"outside the env's action bounds"),
        ((states[:0], actions[:0]), r"holds no states"),
    ]


@pytest.mark.parametrize("initial, message", bad_initial_cases())
def test_bad_initial_data_are_refused(initial, message):
    with pytest.raises(ValueError, match=message):
        distill(LinearTeacher(), make_env(), FAST, initial=initial, progress=False)


class OutOfBounds(LinearTeacher):
    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        return np.array([1.5], np.float32), state


class NaNTeacher(LinearTeacher):
    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        return np.array([np.nan], np.float32), state


class TwoActions(LinearTeacher):
    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        return np.zeros(2, np.float32), state


@pytest.mark.parametrize(
    "teacher, message",
    [
        (OutOfBounds(), r"outside the env's action bounds"),
        (NaNTeacher(), r"non-finite action"),
        (TwoActions(), r"shape \(2,\).*env's actions have shape \(1,\)"),
    ],
)
def test_bad_teacher_actions_are_refused(teacher, message):
    with pytest.raises(ValueError, match=message):
        distill(teacher, make_env(), FAST, progress=False)


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"beta0": 1.5}, r"DistillConfig\.beta0 must be in \[0, 1\]"),
        ({"epochs": 0}, r"DistillConfig\.epochs must be >= 1"),
        ({"hidden_sizes": (64, 0)}, r"DistillConfig\.hidden_sizes"),
        ({"learning_rate": 0.0}, r"DistillConfig\.learning_rate must be > 0"),
    ],
)
def test_bad_configs_name_the_field(changes, message):
    with pytest.raises(ValueError, match=message):
        FAST.replace(**changes)


class SlowTeacher(LinearTeacher):
    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        time.sleep(0.005)
        return super().predict(obs, state, episode_start, deterministic)


def test_time_predict_times_one_observation_per_call():
    result = distill(LinearTeacher(), make_env(), FAST.replace(iterations=0, epochs=1), progress=False)
    teacher = SlowTeacher()
    timings = time_predict(result.model, teacher, result.observations[:11])
    assert teacher.calls == 11 and teacher.starts == [0]
    assert timings.calls == 10 and timings.teacher_s >= 0.005
    assert timings.student_s < timings.teacher_s and timings.speedup == timings.teacher_s / timings.student_s
    summary = distill(LinearTeacher(), make_env(), FAST.replace(iterations=0, timing_observations=5), progress=False)
    assert summary.summary["predict_timings"]["calls"] == 5


def test_an_mpc_teacher_is_reseeded_per_episode():
    # CEM samples noise: without reseeding, the same episode labelled twice by one planner differs.
    env = make_env(0.3)
    config = planner_preset(
        "cartpole-swingup", n_particles=16, horizon_s=0.3, point_dt=0.1, replan_interval_s=None, dynamics_dt=None
    )
    teacher = true_model_policy(env, config, seed=0)
    schedule = FAST.replace(iterations=0, bc_episodes=1, epochs=1, eval_episodes=0)
    first = distill(teacher, env, schedule, progress=False)
    second = distill(teacher, env, schedule, progress=False)
    np.testing.assert_array_equal(first.actions, second.actions)
    assert np.ptp(first.actions) > 0.1  # the planner did act


def test_the_best_scoring_iteration_is_returned_and_saved(tmp_path, monkeypatch):
    module = importlib.import_module("mbrl_gym.agents.distill")  # the package exports a function of that name

    # Scores that fall with each iteration (the student's episodes are too short to rank students here).
    evaluated = []
    monkeypatch.setattr(
        module, "_evaluate", lambda student, env, config: evaluated.append(1) or [10.0 - len(evaluated)]
    )
    result = distill(LinearTeacher(), make_env(), FAST, out_dir=tmp_path / "best", progress=False)
    assert result.iteration == 0 and result.summary["selected_iteration"] == 0
    first = TD3.load(tmp_path / "best" / "iterations" / "000" / "student.zip")
    last = TD3.load(tmp_path / "best" / "iterations" / "002" / "student.zip")
    for name, folder in (("returned", result.model), ("saved", TD3.load(result.path))):
        for a, b in zip(actor_parameters(folder), actor_parameters(first), strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)
    assert any(not torch.equal(a, b) for a, b in zip(actor_parameters(first), actor_parameters(last), strict=True))
    # A rerun of the finished folder takes the selected student from its file.
    again = distill(LinearTeacher(), make_env(), FAST, out_dir=tmp_path / "best", progress=False)
    for a, b in zip(actor_parameters(again.model), actor_parameters(first), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    evaluated.clear()
    kept_last = distill(LinearTeacher(), make_env(), FAST.replace(keep="last"), progress=False)
    assert kept_last.iteration == 2
    for a, b in zip(actor_parameters(kept_last.model), actor_parameters(last), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_collect_steps_cut_the_dagger_episodes_only():
    teacher = LinearTeacher()
    result = distill(teacher, make_env(), FAST.replace(iterations=2, collect_steps=20), progress=False)
    assert [row["labelled_states"] for row in result.history] == [100, 20, 20]
    assert teacher.starts == [0, 50, 100, 120] and teacher.calls == 140


def test_the_best_of_the_candidates_is_kept(monkeypatch):
    module = importlib.import_module("mbrl_gym.agents.distill")  # the package exports a function of that name

    env = make_env()
    config = FAST.replace(iterations=0, candidates=3)
    single = distill(LinearTeacher(), env, config.replace(candidates=1), progress=False)
    # With the env's own scores: the kept student is the best-scoring candidate.
    result = distill(LinearTeacher(), env, config, progress=False)
    row = result.history[0]
    assert len(row["candidate_scores"]) == 3 and row["student_score"] == max(row["candidate_scores"])
    assert row["candidate_scores"][0] == single.history[0]["student_score"]  # candidate 0 is the plain run's student
    # Ranked by given scores: candidate 1, a fresh network unlike candidate 0.
    scores = iter([1.0, 5.0, 3.0])
    monkeypatch.setattr(module, "_evaluate", lambda student, env, config: [next(scores)])
    ranked = distill(LinearTeacher(), env, config, progress=False)
    assert ranked.history[0]["candidate"] == 1 and ranked.history[0]["candidate_scores"] == [1.0, 5.0, 3.0]
    pairs = zip(actor_parameters(ranked.model), actor_parameters(single.model), strict=True)
    assert any(not torch.equal(a, b) for a, b in pairs)
    again = iter([1.0, 5.0, 3.0])
    monkeypatch.setattr(module, "_evaluate", lambda student, env, config: [next(again)])
    repeat = distill(LinearTeacher(), env, config, progress=False)
    for a, b in zip(actor_parameters(ranked.model), actor_parameters(repeat.model), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"candidates = 3 needs eval_episodes >= 1"):
        config.replace(eval_episodes=0)


class ActionRecorder(gym.Wrapper):
    """Keeps every action the env was stepped with."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.actions: list[np.ndarray] = []

    def step(self, action):
        self.actions.append(np.asarray(action, dtype=np.float64).copy())
        return self.env.step(action)


def test_teacher_noise_perturbs_the_executed_actions_not_the_labels():
    # Bounds [0, 4]: the noise is in units of half the range (2), so 0.05 is a 0.1 standard deviation here.
    env = ActionRecorder(
        gym.wrappers.RescaleAction(make_env(), min_action=np.zeros(1, np.float32), max_action=np.full(1, 4, np.float32))
    )
    teacher = LinearTeacher(offset=2.0, scale=0.5, low=0.0, high=4.0)
    config = FAST.replace(iterations=0, epochs=1, eval_episodes=0, bc_episodes=4, teacher_noise=0.05)
    result = distill(teacher, env, config, progress=False)
    executed = np.concatenate(env.actions[: 4 * 50])[:, None]  # the collection's steps come first
    # The labels are the clean law at the visited states; the executed actions are off it by the noise.
    np.testing.assert_allclose(result.actions, teacher.action(result.observations), atol=1e-6)
    deviation = (executed - result.actions).ravel()
    assert 0.08 < deviation.std() < 0.12 and abs(deviation.mean()) < 0.03, (deviation.mean(), deviation.std())
    # So the visited states leave the teacher's own path from the same seed.
    assert np.abs(result.observations[:50] - teacher_states(teacher, env, config.episode_seed(0, 0))).max() > 1e-3
    assert result.summary["teacher_noise"] == 0.05
    # Seeded: the same config draws the same noise.
    again = distill(teacher, env, config, progress=False)
    np.testing.assert_array_equal(again.observations, result.observations)


def test_teacher_noise_is_recorded_only_where_set():
    assert "teacher_noise" not in DistillConfig().to_dict()  # folders of runs made before it still resume
    assert DistillConfig(teacher_noise=0.2).to_dict()["teacher_noise"] == 0.2
    assert DistillConfig.from_dict(DistillConfig(teacher_noise=0.2).to_dict()).teacher_noise == 0.2
    with pytest.raises(ValueError, match="teacher_noise must be >= 0"):
        DistillConfig(teacher_noise=-0.1)


def test_clean_bc_episodes_run_the_first_bc_episodes_without_the_noise():
    env = ActionRecorder(make_env())
    teacher = LinearTeacher()
    noisy = FAST.replace(iterations=0, epochs=1, eval_episodes=0, bc_episodes=4, teacher_noise=0.05)
    mixed = noisy.replace(clean_bc_episodes=2)
    all_noisy = distill(teacher, env, noisy, progress=False)
    env.actions.clear()
    result = distill(teacher, env, mixed, progress=False)
    executed = np.concatenate(env.actions[: 4 * 50])[:, None]
    np.testing.assert_allclose(result.actions, teacher.action(result.observations), atol=1e-6)
    # Episodes 0 and 1 are the teacher's own (executed = label, its states from the seed), 2 and 3 carry the noise.
    np.testing.assert_allclose(executed[:100], result.actions[:100], atol=1e-6)
    assert np.abs(executed[100:] - result.actions[100:]).std() > 0.03
    for j in (0, 1):
        own = teacher_states(teacher, env, mixed.episode_seed(0, j))
        np.testing.assert_allclose(result.observations[50 * j : 50 * (j + 1)], own, atol=1e-6)
    # The noisy episodes are the ones the all-noisy run collected (each episode has its own noise stream).
    np.testing.assert_array_equal(result.observations[100:], all_noisy.observations[100:])
    assert result.summary["clean_bc_episodes"] == 2
    assert mixed.to_dict()["clean_bc_episodes"] == 2 and "clean_bc_episodes" not in noisy.to_dict()


def test_clean_bc_episodes_errors_name_the_fix():
    with pytest.raises(ValueError, match="needs teacher_noise > 0"):
        DistillConfig(clean_bc_episodes=1)
    with pytest.raises(ValueError, match="more than bc_episodes"):
        DistillConfig(teacher_noise=0.1, bc_episodes=2, clean_bc_episodes=3)
    with pytest.raises(ValueError, match="clean_bc_episodes must be >= 0"):
        DistillConfig(teacher_noise=0.1, clean_bc_episodes=-1)
