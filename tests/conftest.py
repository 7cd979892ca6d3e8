import os

# Two cores are shared by everything on the CI machine: keep BLAS and torch to one thread each.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def local_ray():
    """A private local Ray with 2 CPUs (the machine's), shared by the tests that run tasks on Ray and shut
    down after them. address="local" never joins another cluster running on the machine."""
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}})
    yield ray
    ray.shutdown()
