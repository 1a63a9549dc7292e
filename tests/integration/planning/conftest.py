"""A small collected data set shared by the planning integration tests (collected once per session)."""
import pytest

from bench.planner.collect import CollectConfig, collect


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("planning_data")
    cfg = CollectConfig(samples=42, workers=1, shard_size=21, seed=5, near_fraction=0.5)
    manifest = collect(cfg, out, progress=lambda s: None)
    return out, manifest
