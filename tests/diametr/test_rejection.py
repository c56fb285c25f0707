"""DiAMetR (Adapt-RS), appendix I: the rejection sampler and members trained one after another."""

import json

import numpy as np
import pytest

from diametr.adversary import GaussianAdversary
from diametr.build import FamilyBuild
from diametr.family import FamilyAgent, FamilyError, load_family
from diametr.member import train_member
from diametr.rejection import SUFFIX, RejectionSampler, applies_to, previous_q_phi, suffix


def test_rejection_sampling_keeps_latents_the_previous_member_finds_unlikely():
    adversary = GaussianAdversary(2, 0.5)
    prior = {"mu": [0.0, 0.0], "sigma": [1.0, 1.0]}
    beta = -np.log(2 * np.pi) - 0.5 * 1.5**2  # log N(z; 0, I) at radius 1.5
    sampler = RejectionSampler(adversary, prior, beta)
    z = sampler(50, np.random.default_rng(0))
    assert z.shape == (50, 2) and (np.hypot(z[:, 0], z[:, 1]) >= 1.5 - 1e-6).all()
    assert 0.2 < sampler.acceptance < 0.45  # P(|z| >= 1.5) = exp(-1.125) = 0.32 under q_phi = prior
    impossible = RejectionSampler(adversary, prior, beta=-1e6, max_rounds=2)
    z = impossible(10, np.random.default_rng(0))  # nothing meets it: the least likely draws fill in
    assert z.shape == (10, 2) and impossible.acceptance == 0.0
    rng = np.random.default_rng(0)
    drawn = np.concatenate([adversary.sample(10, rng), adversary.sample(10, rng)])  # the same two rounds
    farthest = np.sort(np.hypot(drawn[:, 0], drawn[:, 1]))[-10:]
    assert np.sort(np.hypot(z[:, 0], z[:, 1])) == pytest.approx(farthest)
    with pytest.raises(ValueError, match="previous must hold mu and sigma > 0"):
        RejectionSampler(adversary, {"mu": [0.0], "sigma": [1.0]}, -45.0)


def test_adapt_rs_trains_members_one_after_another_with_the_previous_q_phi(rl2_run, tmp_path):
    """Appendix I: member i's adversary keeps KL in (eps_{i-1}, eps_i) and its imagined tasks are rejection-sampled
    against member i-1's q_phi; the records are DiAMetR (Adapt-RS)."""
    out = tmp_path / "fam-rs"
    build = FamilyBuild("PointNav-OOS", rl2_run, out, "smoke", rejection_sampling=True, epsilons=(0.0, 0.2, 0.4))
    build.prepare()
    zero, first = build.member_job(0.0), build.member_job(0.2)  # 0.2 needs only the prior after epsilon 0
    assert build.member_job(0.4) is None  # its predecessor has not finished
    assert zero.epsilon == 0.0 and zero.previous_q is None and zero.previous_epsilon is None
    assert first.epsilon == 0.2 and first.previous_epsilon == 0.0
    assert first.previous_q == {"mu": [0.0] * 16, "sigma": [1.0] * 16}  # after RL2: the prior
    summary = train_member(first)
    assert {"lambda_lower", "acceptance"} <= set(summary["trace"])
    second = build.member_job(0.4)
    assert second.epsilon == 0.4 and second.previous_epsilon == 0.2
    assert second.previous_q == summary["q_phi"]
    train_member(second)
    with pytest.raises(FamilyError, match=r"members \[0.0\] have not finished"):
        build.finish()
    train_member(zero)
    build.finish()
    meta = json.loads((out / "family.json").read_text())
    assert meta["rejection_sampling"] is True and meta["epsilons"] == [0.0, 0.2, 0.4]
    assert FamilyAgent(load_family(out), "adapt").method == "diametr-adapt-rs"
    assert FamilyAgent(load_family(out), "conservative").method == "diametr-conservative-rs"
    with pytest.raises(FamilyError, match="Adapt-RS .* not PointNav-IS"):
        FamilyBuild("PointNav-IS", rl2_run, tmp_path / "x", "smoke", rejection_sampling=True)


def test_the_member_after_rl2_samples_against_the_prior_and_later_ones_wait_for_their_predecessor():
    finished = {0.2: {"mu": [0.5, 0.0], "sigma": [1.2, 1.0]}}
    assert previous_q_phi(0.0, 2, finished.get) == {"mu": [0.0, 0.0], "sigma": [1.0, 1.0]}  # q^0: N(0, I)
    assert previous_q_phi(0.2, 2, finished.get) == finished[0.2]
    assert previous_q_phi(0.4, 2, finished.get) is None  # still training: the member waits


def test_adapt_rs_applies_to_reward_shift_oos_suites_and_names_its_families_with_one_suffix():
    assert applies_to("PointNav-OOS")
    assert not applies_to("PointNav-IS") and not applies_to("WindNav-OOS")  # in support; dynamics shift
    assert SUFFIX == suffix(True) == "-rs" and suffix(False) == ""
