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


def test_a_familys_own_row_applies_to_its_suites_only_and_overrides_still_win():
    from diametr.adversary import AdversaryConfig

    assert diametr_config("ObjectLoc-OOS", "default").adversary.trajectories == 32  # the Fetch physics' row
    assert diametr_config("ObjectLoc-IS", "default").epsilons == (0.0, 0.1, 0.2, 0.3, 0.4)  # still halved in support
    assert diametr_config("WheeledNav-OOS", "default").adversary.trajectories == 100  # Table 4 elsewhere
    assert diametr_config("ObjectLoc-OOS", "paper").adversary.trajectories == 100  # the paper's row is the paper's
    # the reward space in units of the targets' spread, on every ObjectLoc budget but the smoke one; not elsewhere
    assert diametr_config("ObjectLoc-OOS", "default").standardise_reward_space
    assert diametr_config("ObjectLoc-OOS", "paper").standardise_reward_space
    assert not diametr_config("PointNav-OOS", "default").standardise_reward_space
    assert not diametr_config("WheeledNav-OOS", "paper").standardise_reward_space
    override = AdversaryConfig(trajectories=64)
    assert diametr_config("ObjectLoc-OOS", "default", adversary=override).adversary == override


def test_an_unknown_budget_is_refused_naming_the_allowed_ones():
    with pytest.raises(ValueError, match="budget must be one of smoke, default, paper, got 'big'"):
        diametr_config("PointNav-OOS", "big")
