"""The one settings convention (`rbmtransfer._config`): each rule's message names the field,
a cross-field hook runs after the field rules, static fields are structure and numbers are
traced leaves, and the library's records (and their old names) are all of this kind."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import _config as cf
from rbmtransfer import align, baselines, guard, rbm, rl, tasks


@cf.record
class Demo:
    """Every rule on one record (the tests' own)."""
    steps: int = cf.field(3, cf.positive_int, static=True)
    extra: int = cf.field(0, cf.count, static=True)
    rate: float = cf.field(0.1, cf.positive)
    gamma: float = cf.field(0.9, cf.in_range(0.0, 1.0))
    decay: float = cf.field(0.0, cf.in_range(0.0))
    share: float = cf.field(0.5, cf.in_interval(0.0, 1.0, "()"), static=True)
    mode: str = cf.field("fast", cf.one_of("fast", "exact"), static=True)
    on: bool = cf.field(True, cf.flag, static=True)
    scales: tuple = cf.field((1.0, 2.0), cf.tuple_of(cf.positive), static=True,
                             convert=lambda t: tuple(float(x) for x in t))
    cap: int | None = cf.field(None, cf.optional(cf.positive_int), static=True)
    # Checked only in "exact" mode.
    tol: float = cf.field(1e-3, cf.positive, when=lambda c: c.mode == "exact")

    def __post_check__(self, label):
        if self.extra > self.steps:
            raise ValueError(f"{label('extra')} ({self.extra}) must not exceed "
                             f"{label('steps')} ({self.steps})")


@pytest.mark.parametrize("change, match", [
    ({"steps": 0}, r"^config\.steps must be positive and finite, got 0$"),
    ({"steps": 2.0}, r"^config\.steps must be a positive integer, got 2\.0$"),
    ({"steps": True}, r"^config\.steps must be a positive integer, got True$"),
    ({"extra": -1}, r"^config\.extra must be a non-negative integer, got -1$"),
    ({"rate": 0.0}, r"^config\.rate must be positive and finite, got 0\.0$"),
    ({"rate": float("inf")}, r"^config\.rate must be positive and finite"),
    ({"rate": "a"}, r"^config\.rate must be a positive number, got 'a'$"),
    ({"gamma": 1.5}, r"^config\.gamma must be in \[0, 1\], got 1\.5$"),
    ({"gamma": float("nan")}, r"^config\.gamma must be in \[0, 1\]"),
    ({"gamma": None}, r"^config\.gamma must be a number, got None$"),
    ({"decay": -1.0}, r"^config\.decay must be >= 0 and finite, got -1\.0$"),
    ({"share": 1.0}, r"^config\.share must be a number in \(0, 1\), got 1\.0$"),
    ({"share": 0.0}, r"^config\.share must be a number in \(0, 1\)"),
    ({"share": False}, r"^config\.share must be a number in \(0, 1\), got False$"),
    ({"mode": "fats"}, r"^unknown config\.mode 'fats'; expected one of 'fast', 'exact' "
                       r"\(did you mean 'fast'\?\)$"),
    ({"on": 1}, r"^config\.on must be True or False, got 1$"),
    ({"scales": ()}, r"^config\.scales must be a non-empty tuple of positive numbers, got \(\)$"),
    ({"scales": (1.0, -2.0)}, r"^config\.scales must be a non-empty tuple of positive numbers"),
    ({"scales": 1.0}, r"^config\.scales must be a non-empty tuple of positive numbers"),
    ({"cap": 0}, r"^config\.cap must be positive"),
    ({"mode": "exact", "tol": 0.0}, r"^config\.tol must be positive"),
    ({"extra": 5}, r"^config\.extra \(5\) must not exceed config\.steps \(3\)$"),
])
def test_each_rule_names_the_field(change, match):
    with pytest.raises(ValueError, match=match):
        cf.check(Demo(**change), Demo)


def test_the_name_prefix_and_the_record_kind():
    with pytest.raises(ValueError, match=r"^settings\.steps must be positive"):
        cf.check(Demo(steps=0), Demo, "settings")
    with pytest.raises(ValueError, match=r"^steps must be positive"):   # bare keywords
        cf.check(Demo(steps=0), Demo, "")
    with pytest.raises(ValueError, match=r"^extra \(5\) must not exceed steps \(3\)$"):
        cf.check(Demo(extra=5), Demo, "")
    with pytest.raises(ValueError, match=r"^config must be a Demo, got dict$"):
        cf.check({"steps": 3}, Demo)
    with pytest.raises(ValueError, match=r"^config must be an LSPIConfig, got SarsaConfig$"):
        cf.check(rl.SarsaConfig(), rl.LSPIConfig)


def test_accepted_values_pass_and_converts_apply():
    ok = Demo(steps=np.int64(2), extra=2, rate=np.float32(0.5), gamma=1, decay=0, share=0.25,
              scales=[1, 3], cap=4, tol=-1.0)   # tol: not checked in "fast" mode
    out = cf.check(ok, Demo)
    assert out.scales == (1.0, 3.0) and all(type(s) is float for s in out.scales)
    assert out._replace(scales=ok.scales) == ok
    plain = Demo()
    assert cf.check(plain, Demo).scales == plain.scales


def test_a_field_without_a_rule_is_refused():
    with pytest.raises(TypeError, match=r"fields \['b'\] are not declared"):
        @cf.record
        class Bad:
            a: int = cf.field(1, cf.positive_int, static=True)
            b: int = 2
    with pytest.raises(TypeError, match="rule must be a Rule"):
        cf.field(1, lambda n, v: None)
    with pytest.raises(ValueError, match="bounds must be one of"):
        cf.in_interval(0.0, 1.0, "[[")


def test_static_fields_are_structure_and_numbers_are_traced_leaves():
    leaves, tree = jax.tree.flatten(Demo())
    assert leaves == [0.1, 0.9, 0.0, 1e-3]                      # rate, gamma, decay, tol
    assert Demo._static_fields == ("steps", "extra", "share", "mode", "on", "scales", "cap")
    assert Demo()._fields[:3] == ("steps", "extra", "rate")
    assert Demo()._asdict()["mode"] == "fast"
    # A new number reuses the compiled program; a new static field compiles another.
    traces = []

    @jax.jit
    def f(c):
        traces.append(1)
        return c.rate * c.steps

    tol.same_math(f(Demo()), np.float32(0.3), terms=2)
    tol.same_math(f(Demo(rate=0.2)), np.float32(0.6), terms=2)
    assert len(traces) == 1
    f(Demo(steps=4))
    assert len(traces) == 2
    # Under a trace the numbers are tracers: their rules skip them, the static ones run.
    jax.eval_shape(lambda c: cf.check(c, Demo).rate, Demo(rate=jnp.float32(0.2)))
    with pytest.raises(ValueError, match=r"^config\.steps must be positive"):
        jax.eval_shape(lambda c: cf.check(c, Demo).rate, Demo(steps=0))
    # vmapped over a number: one program for a batch of rates.
    out = jax.vmap(lambda r: f(Demo(rate=r)))(jnp.array([0.1, 0.2]))
    assert out.shape == (2,)


def test_an_all_static_record_is_hashable_and_has_no_leaves():
    for record in (align.SearchConfig(), align.RefineConfig(), guard.GuardConfig(),
                   baselines.SparseMappingConfig()):
        assert jax.tree.leaves(record) == []
        assert hash(record) == hash(type(record)())
        assert dataclasses.is_dataclass(record)
    assert hash(rl.LSPIConfig()) == hash(rl.LSPIConfig())


def test_the_library_records_and_their_old_names():
    assert align.SearchSettings is align.SearchConfig
    assert align.search.SearchSettings is align.SearchConfig
    assert align.RefineSettings is align.RefineConfig
    assert guard.GuardSettings is guard.GuardConfig is align.GuardConfig
    assert align.GuardSettings is guard.GuardConfig
    assert align.MASTER_SETTINGS == align.SearchConfig(
        reward_aware=False, coarse_scales=(1.0,), fine_octaves=0.0, spread_scales=False,
        polish_steps=0)
    for kind in (align.SearchConfig, align.RefineConfig, guard.GuardConfig, rl.LSPIConfig,
                 rl.SarsaConfig, rl.OnlineLSPIConfig, rbm.TrainConfig,
                 baselines.SparseMappingConfig):
        assert kind.__name__.endswith("Config")
        assert all("rule" in f.metadata for f in dataclasses.fields(kind))
        assert cf.check(kind(), kind) == kind()


def test_the_online_config_rules():
    with pytest.raises(ValueError, match=r"^online\.samples_per_round \(15\) must be a multiple "
                                         r"of online\.num_envs \(10\)$"):
        cf.check(rl.OnlineLSPIConfig(samples_per_round=15), rl.OnlineLSPIConfig, "online")
    with pytest.raises(ValueError, match=r"^online\.warm_start must be True or False"):
        cf.check(rl.OnlineLSPIConfig(warm_start=None), rl.OnlineLSPIConfig, "online")
    assert jax.tree.leaves(rl.OnlineLSPIConfig()) == [0.1]       # explore_epsilon is traced


def test_factories_take_their_record_whole_or_its_keywords():
    with pytest.raises(ValueError, match=r"^config\.n_atoms must be positive"):
        baselines.sparse_coded_mapping(baselines.SparseMappingConfig(n_atoms=0))
    with pytest.raises(ValueError, match=r"^n_atoms must be positive"):
        baselines.sparse_coded_mapping(n_atoms=0)
    with pytest.raises(TypeError, match="not both"):
        baselines.sparse_coded_mapping(baselines.SparseMappingConfig(), n_atoms=4)
    with pytest.raises(ValueError, match=r"^config must be a SparseMappingConfig, got int"):
        baselines.sparse_coded_mapping(16)
    tasks_ = tasks.make("cartpole")
    with pytest.raises(ValueError, match=r"^online\.num_envs must be positive"):
        rl.online_lspi(jax.random.key(0), *tasks_, rl.cartpole_basis(), rl.LSPIConfig(),
                       online=rl.OnlineLSPIConfig(num_envs=0))
    with pytest.raises(TypeError, match="online_lspi takes online or its fields as keywords"):
        rl.online_lspi(jax.random.key(0), *tasks_, rl.cartpole_basis(), rl.LSPIConfig(),
                       online=rl.OnlineLSPIConfig(), num_envs=2)
