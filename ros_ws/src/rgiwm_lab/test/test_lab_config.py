"""The fake car's parameter file (config/fake_car.yaml) is the dataclass defaults, and its
default plant factory is this package's Table III plant."""

from pathlib import Path

from rgiwm_can_bridge.params import FakeCarParams, load_fake_car_params
from rgiwm_lab.fake_car import load_plant_factory, table3_plant

CONFIG = Path(__file__).resolve().parents[1] / 'config'


def test_default_file_equals_the_dataclass_defaults():
    assert load_fake_car_params(CONFIG / 'fake_car.yaml') == FakeCarParams()


def test_the_default_plant_factory_is_the_table3_plant_of_this_package():
    assert load_plant_factory(FakeCarParams().plant_factory) is table3_plant
