"""Job ids, stage outcomes and the scheduler, without running a stage."""

import pytest

from mbrl_gym.experiments.jobs import Job, JobId, StageKind, StageOutcome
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
