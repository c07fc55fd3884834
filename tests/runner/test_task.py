"""rlc_cli/runner/task.py, "the checked jobs": what `rlc run`'s check hands to its Hydra jobs. A job whose composed
config is the config the check validated takes the check's RunConfig (with the job's run-time out_dir) and, once,
the plant its preflight built; any other config is validated by the job itself, as before. The counts of a whole run
are in tests/test_startup.py, the sweep's Hydra patches of task.py in tests/test_hydra_internals.py."""
import pytest

from rlc_cli.compose import compose_data, hydra_context
from rlc_cli.config import ConfigError, validate
from rlc_cli.runner import task


@pytest.fixture
def checked(monkeypatch):
    """A fresh hand-over table and a count of the validations the job makes itself."""
    monkeypatch.setattr(task, "CHECKED", {})
    made = []
    monkeypatch.setattr(task, "validate", lambda data: made.append(data) or validate(data))
    return made


def _data(*overrides) -> dict:
    with hydra_context():
        return compose_data(["runner.steps=2", *overrides])


def test_the_same_config_takes_the_checks_runconfig_and_its_plant_once(checked):
    data = _data()
    rc, built = validate(data), ("plant", "scenario")
    task.hand_over(data, rc, built)
    got, plant = task.checked_job({**data, "out_dir": "/tmp/the-run"})
    assert (plant, checked) == (built, [])
    assert got == rc.model_copy(update={"out_dir": "/tmp/the-run"}) == validate({**data, "out_dir": "/tmp/the-run"})
    again, plant = task.checked_job({**data, "out_dir": "/tmp/another-run"})  # one plant object serves one run
    assert (again.out_dir, plant, checked) == ("/tmp/another-run", None, [])
    task.hand_over(data, rc)  # checked once more (a second job of the same config): the plant is not replaced
    assert task.CHECKED[task.job_key(data)].built is None


def test_a_config_the_check_did_not_validate_is_validated_by_the_job(checked):
    data = _data()
    task.hand_over(data, validate(data), ("plant", "scenario"))
    other = _data("seed=3")
    rc, plant = task.checked_job({**other, "out_dir": "/tmp/r"})
    assert (rc.seed, plant, len(checked)) == (3, None, 1)
    with pytest.raises(ConfigError, match="out_dir"):  # an out_dir the check never saw is validated too
        task.checked_job({**data, "out_dir": 123})
    assert task.CHECKED[task.job_key(data)].built == ("plant", "scenario")


def test_the_table_is_bounded(checked, monkeypatch):
    monkeypatch.setattr(task, "MAX_CHECKED", 1)
    a, b = _data(), _data("seed=1")
    task.hand_over(a, validate(a))
    task.hand_over(b, validate(b))
    assert list(task.CHECKED) == [task.job_key(a)]
    task.checked_job(b)
    assert len(checked) == 1
