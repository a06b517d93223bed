"""One registry of forecaster names: every list and resolver of the project reads it."""

from __future__ import annotations

import numpy as np
import pytest

import forecaster
from forecaster import ForecasterError, registry
from hrc_env.config import FORECASTERS, check_forecaster_name
from hrc_env.errors import ConfigError
from hrc_env.safety import evaluate
from hrc_env.safety.layer import OracleForecaster, make_forecaster


def test_every_list_of_names_is_the_registry():
    assert registry.NAMES == ("sesgcn", "sts", "dctmlp", "dctmlp_gated", "zero_velocity",
                              "const_velocity", "oracle")
    assert FORECASTERS == registry.NAMES and evaluate.FORECASTERS == registry.NAMES
    assert evaluate.LEARNT == registry.LEARNT == ("sesgcn", "sts", "dctmlp")
    assert forecaster.NAMES == registry.LEARNT + registry.BASELINES
    assert registry.GATED == ("dctmlp_gated",)
    assert set(registry.NAMES) == set(registry.LEARNT + registry.GATED + registry.BASELINES
                                      + ("oracle",))
    for info in registry.REGISTRY.values():
        assert info.description and info.kind in ("learnt", "gated", "baseline", "oracle")
        assert (info.weights is not None) == (info.kind in ("learnt", "gated"))
        assert (info.exact in registry.LEARNT) == (info.kind == "gated")


def test_cli_choices_come_from_the_registry():
    from hrc_env.cli import build_parser

    parser = build_parser()
    args = parser.parse_args(["eval", "collisions", "--forecasters", *registry.NAMES])
    assert tuple(args.forecasters) == registry.NAMES
    with pytest.raises(SystemExit):
        parser.parse_args(["eval", "collisions", "--forecasters", "psychic"])
    with pytest.raises(SystemExit):
        parser.parse_args(["forecaster", "train", "--data", "x", "--out", "y", "--arch",
                           "zero_velocity"])


@pytest.mark.parametrize("name", ["zero_velocity", "const_velocity"])
def test_baselines_resolve_to_working_forecasters(name):
    past = np.cumsum(np.full((1, 10, 15, 3), 0.01), axis=1)
    model = registry.resolve(name)
    future = model.predict(past)
    assert future.shape == (1, 25, 15, 3)
    moving = name == "const_velocity"
    assert np.allclose(future[0, -1] - past[0, -1], 0.25 if moving else 0.0)
    assert type(make_forecaster(name)) is type(model)


def test_oracle_resolves_to_the_env_fed_object_with_its_horizon():
    oracle = registry.resolve("oracle", horizon=7)
    assert isinstance(oracle, OracleForecaster) and oracle.horizon == 7
    assert oracle.predict(np.zeros((1, 10, 15, 3))).shape == (1, 7, 15, 3)


def test_objects_pass_through_and_learnt_names_load_their_weights():
    model = forecaster.make("zero_velocity")
    assert registry.resolve(model) is model and make_forecaster(model) is model
    shipped = registry.resolve("sesgcn")
    assert shipped.predict(np.zeros((1, 10, 15, 3))).shape == (1, 25, 15, 3)
    try:
        registry.resolve("sts")
    except ForecasterError as exc:  # no shipped STS-GCN weights in this checkout
        assert "forecaster train --arch sts" in str(exc)


def test_unknown_names_fail_the_same_way_everywhere():
    with pytest.raises(ForecasterError, match="unknown forecaster 'psychic'.*'oracle'"):
        registry.resolve("psychic")
    for call in (make_forecaster, check_forecaster_name, evaluate.resolve_forecaster):
        with pytest.raises(ConfigError, match="unknown forecaster 'psychic'.*'zero_velocity'"):
            call("psychic")
    # the benchmark takes names only; the env also takes checkpoints
    with pytest.raises(ConfigError, match="unknown forecaster 'a.pt'"):
        evaluate.resolve_forecaster("a.pt")
    check_forecaster_name("runs/a.pt")
    with pytest.raises(ConfigError, match="forecaster '/no/such.pt'"):
        make_forecaster("/no/such.pt")
