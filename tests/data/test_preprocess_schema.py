"""conf/data/preprocess/default.yaml and PreprocessConfig cannot drift: the YAML is merged onto the dataclass
schema (unknown keys and wrong types are refused, naming the file) and its values are the dataclass defaults."""

import dataclasses

import pytest
from omegaconf import OmegaConf

from mammoth.data.cli import DEFAULT_PREPROCESS_YAML, _load_preprocess_config
from mammoth.data.preprocess import PreprocessConfig, PreprocessError


def test_default_yaml_equals_the_dataclass_defaults():
    schema = OmegaConf.to_container(OmegaConf.structured(PreprocessConfig))
    assert OmegaConf.to_container(OmegaConf.load(DEFAULT_PREPROCESS_YAML)) == schema
    assert _load_preprocess_config(None, {}) == PreprocessConfig()


@pytest.mark.parametrize("text,key", [("rate_hzz: 4.0\n", "rate_hzz"), ("image_size: large\n", "image_size"),
                                      ("labels:\n  num_waypoint: 8\n", "num_waypoint")])
def test_user_yaml_is_checked_against_the_schema(tmp_path, text, key):
    user = tmp_path / "my.yaml"
    user.write_text(text)
    with pytest.raises(PreprocessError, match=key) as err:
        _load_preprocess_config(str(user), {})
    assert str(user) in str(err.value)


def test_overrides_keep_types():
    cfg = _load_preprocess_config(None, {"rate_hz": 2, "decode_threads": 0})
    assert cfg.rate_hz == 2.0 and isinstance(cfg.rate_hz, float) and cfg.decode_threads == 0
    assert isinstance(cfg.point_range_x, tuple) and dataclasses.is_dataclass(cfg.labels)
