"""The budget table's checks and per-suite settings."""

import pytest

from diametr.config import check_epsilons, diametr_config


@pytest.mark.parametrize(
    ("epsilons", "message"),
    [
        ([0.0, -0.1], "finite numbers >= 0, got -0.1"),
        ([0.0, float("nan")], "finite numbers >= 0, got nan"),
        ([0.0, 0.4, 0.2], "strictly increasing"),
        ([0.1, 0.2], "must start at 0"),
        ([], "must not be empty"),
    ],
)
def test_bad_epsilons_are_refused(epsilons, message):
    with pytest.raises(ValueError, match=message):
        check_epsilons(epsilons)


def test_members_train_on_imagined_tasks_only_except_where_dynamics_differ():
    assert diametr_config("PointNav-OOS", "default").imagined_fraction == 1.0  # Algorithm 3's step 7
    assert diametr_config("WindNav-OOS", "default").imagined_fraction == 0.5  # half on real train tasks
    assert diametr_config("WindNav-OOS", "default", imagined_fraction=0.8).imagined_fraction == 0.8  # an override wins


def test_a_bad_adversary_dims_is_refused():
    with pytest.raises(ValueError, match="adversary_dims must be one of active, all, got 'some'"):
        diametr_config("PointNav-OOS", "smoke", adversary_dims="some")


@pytest.mark.parametrize("name", ["member_iterations", "snapshots", "snapshot_tasks"])
@pytest.mark.parametrize("value", [0, -1, 2.5, True])
def test_a_bad_member_budget_or_snapshot_setting_is_refused(name, value):
    with pytest.raises(ValueError, match=f"{name} must be an integer >= 1, got {value!r}"):
        diametr_config("PointNav-OOS", "smoke", **{name: value})
