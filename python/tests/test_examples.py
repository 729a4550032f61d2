"""The examples that need nothing beyond Gymnasium still run and still make their point."""

import importlib.util
import os

EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "examples")


def load(name):
    spec = importlib.util.spec_from_file_location(name, os.path.join(EXAMPLES, name + ".py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_third_party_wrapper_example_predicts_better_than_it_reacts():
    example = load("wrap_third_party_env")
    naive, planned = example.run(plan=False, episodes=2), example.run(plan=True, episodes=2)
    assert planned > naive + 100, (naive, planned)
