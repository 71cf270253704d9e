"""A small continual run (synthetic data, offline evaluation) that a test kills and resumes.

    python kill_worker.py OUT
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from imanip.continual import ContinualLearner, LearnerConfig, Scenario, preset  # noqa: E402
from imanip.evaluation.offline import offline_evaluator  # noqa: E402
from imanip.training import TrainConfig  # noqa: E402
from synthetic_data import synthetic_dataset  # noqa: E402

if __name__ == "__main__":
    torch.set_num_threads(1)
    datasets = {f"s{i}": synthetic_dataset(n=8, seed=i, skill=f"s{i}") for i in range(2)}
    config = LearnerConfig(train=TrainConfig(steps=8, batch_size=2, warmup_steps=1, progress=False), stats_batch=4)
    learner = ContinualLearner(Scenario.parse("B1-1N1", ["s0", "s1"]), preset("imanip"), datasets,
                               offline_evaluator(datasets), sys.argv[1], config, log=lambda *_: None)
    learner.run(resume=True)
