import os

# Two cores are shared by everything on the CI machine: keep BLAS and torch to one thread each.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")


import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# The default suite draws the same examples every run (derandomized), so a commit's CI verdict does not
# depend on luck; `pytest --hypothesis-profile=explore` draws fresh ones (run it to hunt, not to gate:
# benchmarks/fuzz_explore.sh), and what it finds becomes a fixed test of its own.
settings.register_profile("default", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True, database=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


@pytest.fixture(scope="session")
def local_ray():
    """A private local Ray with 2 CPUs (the machine's), shared by the tests that run tasks on Ray and shut
    down after them. address="local" never joins another cluster running on the machine."""
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}})
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def policy():
    """An untrained tiny DiffusionPolicy (torch seed 0, eval mode): the policy the PolicySystem tests
    step (their chunks, not its skill, are what they test)."""
    import torch
    from lapdrake.learning.policy import DiffusionPolicy
    from lapdrake.learning.synthetic import tiny_config
    torch.manual_seed(0)
    return DiffusionPolicy(tiny_config()).eval()


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory):
    """A policy checkpoint trained for one step on a tiny synthetic corpus: real weights and config for
    the tests that build the control stack with a policy (its actions are not what they test)."""
    from lapdrake.learning.synthetic import tiny_config, write_corpus
    from lapdrake.learning.train import train_policy
    root = tmp_path_factory.mktemp("policy")
    write_corpus(root / "data", num_episodes=2, num_frames=24)
    train_policy(root / "data", tiny_config(), root / "ckpt.pt", steps=1, progress=False, log=lambda *_: None)
    return root / "ckpt.pt"
