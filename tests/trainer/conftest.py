"""A tiny synthetic set and tiny training settings shared by the trainer tests."""

import pytest
import torch

torch.set_num_threads(1)


@pytest.fixture(scope="session", autouse=True)
def _encoder_imported_in_the_main_thread():
    """Load the text encoder (sentence-transformers, transformers, huggingface_hub) once, here, before any
    test starts a job thread: CPython 3.11 < 3.11.9 races two threads' AST constructors (gh-106905), and
    that import, done lazily in a job's thread beside another parsing thread, failed the clean-clone
    suite once with 'AST constructor recursion depth mismatch'."""
    try:
        from resem3d.trainer.text import load_encoder
    except ImportError:        # the trainer's extra is not installed: its tests skip themselves
        return
    try:
        load_encoder()
    except Exception:          # a missing model bundle: the tests that need it report it themselves
        pass

TINY = dict(synthetic_scenes=8, num_points=64, centers1=32, centers2=8, knn=8, d_model=32, fusion_layers=1,
            batch_size=4, unlabelled_batch_size=4, iters_per_epoch=2, epochs=2, val_max_expressions=6,
            eval_batch_size=8, method="semi", burn_in_epochs=1, tscs_every=1, tscs_pool=4, tscs_threshold=0.0,
            label_fraction=0.2, threads=1, warmup_steps=0, eval_every=1)


@pytest.fixture(scope="session")
def tiny_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("trainer_cache")


@pytest.fixture
def tiny_params(tiny_cache):
    from resem3d.trainer.train import TrainParams

    def make(**kw):
        return TrainParams(**{**TINY, "cache_dir": str(tiny_cache), **kw})

    return make
