"""One set of contract tests, run over every registered task, corruption family and model.

The checks themselves live in ``mmbench.contracts``, so a plugin's tests and
``mmbench check-plugin NAME`` run exactly these: spaces kept by every wrapper,
Gymnasium's ``check_env``, determinism from a seed, and the shape / dtype contracts the
trainer and the evaluator rely on. A new registration (a plugin included) gets them free.
"""

from __future__ import annotations

import pytest

import tests.helpers  # noqa: F401  (registers the test task, which must pass too)
from mmbench import contracts
from mmbench.corruptions import CORRUPTIONS
from mmbench.models import MODELS
from mmbench.tasks import TASKS


def _skipping(fn, *args):
    try:
        fn(*args)
    except contracts.Skip as e:
        pytest.skip(str(e))


@pytest.fixture(scope="module", params=TASKS.names())
def task(request):
    env = contracts.small_env(request.param)
    yield request.param, env
    env.close()


class TestTaskContract:
    @pytest.mark.parametrize("check", contracts.TASK_CHECKS, ids=lambda c: c.__name__)
    def test_task(self, task, check):
        _skipping(check, task[1])

    @pytest.mark.parametrize("family", CORRUPTIONS.names())
    def test_corruption_keeps_spaces_and_is_paired(self, task, family):
        name, env = task
        _skipping(contracts.corruption_keeps_spaces_and_is_paired, env, name, family)


@pytest.mark.parametrize("model", MODELS.names())
@pytest.mark.parametrize("check", contracts.MODEL_CHECKS, ids=lambda c: c.__name__)
def test_model_contract(model, check):
    check(model)


def test_check_reports_each_check_of_a_name():
    """``mmbench check-plugin``'s engine: one outcome per check, a broken one named."""
    out = contracts.check("concat")
    assert [o.check for o in out] == [c.__name__ for c in contracts.MODEL_CHECKS]
    assert all(o.status == "pass" for o in out), out
    fams = contracts.check("puzzle")
    assert [(o.subject, o.status) for o in fams] == [("puzzle on pendulum-av", "pass")]
