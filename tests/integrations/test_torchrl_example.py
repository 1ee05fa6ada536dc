"""The TorchRL example runs end to end with tiny budgets."""

import importlib.util
import math
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "torchrl_mpc_collector.py"


def test_torchrl_mpc_collector_example_runs(capsys):
    spec = importlib.util.spec_from_file_location("torchrl_mpc_collector", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    returns = module.main(["--steps", "20", "--particles", "16", "--updates", "20"])
    assert set(returns) == {"random", "true_model", "learned_model"}
    assert all(math.isfinite(v) for v in returns.values())
    assert returns["true_model"] > returns["random"]  # seeded: the planner's swing beats random pushes
    assert "true_model: return" in capsys.readouterr().out
