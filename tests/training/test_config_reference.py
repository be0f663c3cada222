import dataclasses

import yaml

from training import reference
from training.config import CurriculumConfig, PPOConfig, TrainConfig


def test_the_committed_training_config_reference_is_what_the_code_generates():
    assert reference.DOC.read_text() == reference.markdown(), "run python -m training.reference --write"
    assert reference.main(["--check"]) == 0


def test_every_field_is_in_the_reference_with_its_default():
    text = reference.markdown()
    for prefix, cls in (("", TrainConfig), ("ppo.", PPOConfig), ("curriculum.", CurriculumConfig)):
        for f in dataclasses.fields(cls):
            assert f"| `{prefix}{f.name}` |" in text
    assert "| `ppo.learning_rate` | `0.0003` |" in text


def test_a_yaml_of_the_documented_defaults_is_the_default_config(tmp_path):
    raw = dataclasses.asdict(TrainConfig())
    path = tmp_path / "defaults.yaml"
    path.write_text(yaml.safe_dump(raw))
    assert TrainConfig.from_yaml(path) == TrainConfig().validate()
