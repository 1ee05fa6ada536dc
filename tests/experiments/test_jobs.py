"""Job ids, stage outcomes and the scheduler, without running a stage."""

import dataclasses

import pytest

from mbrl_gym.experiments import expand, get_experiment
from mbrl_gym.experiments.jobs import Job, JobId, StageKind, StageOutcome
from mbrl_gym.experiments.runner import stage_graph
from mbrl_gym.experiments.scheduler import JobScheduler


def test_job_ids_keep_their_on_disk_form():
    job = JobId.parse("train:cartpole-swingup-deterministic-1a2b")
    assert (job.kind, job.key) == (StageKind.TRAIN, "cartpole-swingup-deterministic-1a2b")
    assert str(job) == "train:cartpole-swingup-deterministic-1a2b"
    assert JobId.parse("evaluate:a:b").key == "a:b"  # only the first colon separates
    with pytest.raises(ValueError, match="unknown stage 'fit'; stages are dataset, train, evaluate"):
        JobId.parse("fit:x")
    with pytest.raises(ValueError, match="must read '<stage>:<key>'"):
        JobId.parse("train")


def test_stage_outcomes_round_trip_through_their_json_form():
    ok = StageOutcome.success({"path": "/data", "wall_s": 1.5})
    assert ok.to_dict() == {"ok": True, "path": "/data", "wall_s": 1.5}
    assert StageOutcome.from_dict(ok.to_dict()) == ok
    failed = StageOutcome.failure(ValueError("bad dt"), "Traceback ...", wall_s=0.5)
    assert failed.to_dict() == {"ok": False, "error": "ValueError: bad dt", "traceback": "Traceback ...", "wall_s": 0.5}
    blamed = failed.blamed_on(JobId(StageKind.TRAIN, "m"))
    assert blamed.to_dict()["failed_stage"] == "train:m" and StageOutcome.from_dict(blamed.to_dict()) == blamed
    assert ok.blamed_on(JobId(StageKind.TRAIN, "m")) is ok


class _Handle:
    def __init__(self, outcome):
        self.outcome = outcome


class _FakeBackend:
    """Runs a job at once: it fails where its key starts with "bad"."""

    slots = None

    def __init__(self):
        self.submitted = []

    def submit(self, job):
        self.submitted.append(job.id)
        if job.id.key.startswith("bad"):
            return _Handle(StageOutcome.failure(RuntimeError(f"{job.id.key} broke")))
        return _Handle(StageOutcome.success({"key": job.id.key}))

    def wait(self, handles):
        return list(handles)

    def result(self, handle):
        return handle.outcome

    def close(self):
        pass


def test_a_failed_dependency_fails_its_dependents_without_running_them():
    data, bad_model, good_model = (
        JobId(StageKind.DATASET, "d"),
        JobId(StageKind.TRAIN, "bad"),
        JobId(StageKind.TRAIN, "m"),
    )
    runs = [JobId(StageKind.EVALUATE, "r1"), JobId(StageKind.EVALUATE, "r2")]
    jobs = [
        Job(data, {}),
        Job(bad_model, {}, (data,)),
        Job(good_model, {}, (data,)),
        Job(runs[0], {}, (bad_model,)),
        Job(runs[1], {}, (good_model,)),
    ]
    backend, settled = _FakeBackend(), []
    outcomes = JobScheduler(backend, lambda job, outcome: settled.append(job.id)).run(jobs)
    assert runs[0] not in backend.submitted and set(settled) == {j.id for j in jobs}
    failed = outcomes[runs[0]]
    assert not failed.ok and failed.failed_stage == bad_model
    assert failed.error == "train:bad failed: RuntimeError: bad broke"
    assert outcomes[runs[1]].ok and outcomes[runs[1]].result == {"key": "r2"}


def test_a_job_waiting_on_a_missing_one_is_an_error():
    job = Job(JobId(StageKind.EVALUATE, "r"), {}, (JobId(StageKind.TRAIN, "never"),))
    with pytest.raises(RuntimeError, match=r"stages wait on stages that never run: \['evaluate:r'\]"):
        JobScheduler(_FakeBackend()).run([job])


class _TwoWorkers:
    """A backend of two slots whose jobs finish one at a time, oldest first, each time the scheduler waits."""

    slots = 2

    def __init__(self):
        self.submitted, self.running, self.most_running = [], [], 0

    def submit(self, job):
        self.submitted.append(job.id)
        self.running.append(job.id)
        self.most_running = max(self.most_running, len(self.running))
        return job.id

    def wait(self, handles):
        oldest = next(job for job in self.running if job in handles)
        self.running.remove(oldest)
        return [oldest]

    def result(self, handle):
        return StageOutcome.success({"key": handle.key})

    def close(self):
        pass


def test_a_free_worker_finishes_a_run_before_it_starts_the_next_model():
    data = JobId(StageKind.DATASET, "d")
    models = [JobId(StageKind.TRAIN, f"m{i}") for i in range(3)]
    runs = [JobId(StageKind.EVALUATE, f"r{i}") for i in range(3)]
    jobs = [
        Job(data, {}),
        *(Job(m, {}, (data,)) for m in models),
        *(Job(r, {}, (m,)) for r, m in zip(runs, models, strict=True)),
    ]
    backend = _TwoWorkers()
    outcomes = JobScheduler(backend).run(jobs)
    assert all(outcome.ok for outcome in outcomes.values()) and len(outcomes) == 7
    assert backend.most_running == 2  # never more jobs in flight than the backend runs
    # m0 ends first: its evaluation takes the free slot before m2, which would otherwise queue ahead of it
    assert backend.submitted == [data, models[0], models[1], runs[0], runs[1], models[2], runs[2]]


def test_a_cascade_of_failures_settles_whatever_the_jobs_order():
    bad, model, run = JobId(StageKind.DATASET, "bad"), JobId(StageKind.TRAIN, "m"), JobId(StageKind.EVALUATE, "r")
    jobs = [Job(run, {}, (model,)), Job(model, {}, (bad,)), Job(bad, {})]  # dependents listed first
    outcomes = JobScheduler(_FakeBackend()).run(jobs)
    assert outcomes[run].failed_stage == bad and outcomes[model].failed_stage == bad


def test_the_stage_graph_takes_the_runs_seed_by_seed(tmp_path):
    study = dataclasses.replace(get_experiment("multi-step", quick=True), tasks=("cartpole-swingup",), seeds=(0, 1))
    plan = expand(study, tmp_path)
    trains = [job.id.key for job in stage_graph(plan, plan.runs) if job.kind == StageKind.TRAIN]
    seed_of = {run.train: run.seed for run in plan.runs}
    horizon_of = {run.train: run.variant.training_overrides["multi_step_horizon"] for run in plan.runs}
    assert [seed_of[key] for key in trains] == [0] * 5 + [1] * 5
    assert [horizon_of[key] for key in trains] == [1, 3, 5, 10, 20] * 2
