"""Task distributions: sampling, densities, support, immutability and argument checks."""

import dataclasses
import math
import pickle

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from shiftbench import Distribution, Exponential, TaskDistribution, Uniform, check_distribution

LAWS = [Uniform(0.0, 0.5), Uniform(0.5, 0.55), Exponential(5.0), Exponential(40.0)]
DISTRIBUTIONS = [TaskDistribution(law, theta) for law in LAWS for theta in (2 * math.pi, math.pi / 2)]


@pytest.mark.parametrize("dist", DISTRIBUTIONS, ids=repr)
def test_samples_have_shape_n_by_2_and_lie_in_the_support(dist):
    x = dist.sample(np.random.default_rng(0), 1000)
    assert x.shape == (1000, 2) and x.dtype == np.float64
    assert dist.contains(x).all()
    assert np.isfinite(dist.log_prob(x)).all()


@pytest.mark.parametrize("dist", DISTRIBUTIONS, ids=repr)
def test_density_integrates_to_one_on_the_plane(dist):
    # Midpoint rule on a fine grid; the 1/r singularity at the origin is integrable.
    half, cells = 1.2, 1500
    centres = -half + (np.arange(cells) + 0.5) * (2 * half / cells)
    x = np.stack(np.meshgrid(centres, centres), axis=-1)
    density = np.exp(dist.log_prob(x))
    mass_inside = dist.magnitude.cdf(half)  # Exp tails beyond the grid
    assert density.sum() * (2 * half / cells) ** 2 == pytest.approx(mass_inside, rel=0.02)


def test_log_prob_matches_the_closed_forms():
    assert Uniform(0.5, 0.55).log_prob(0.52) == pytest.approx(-math.log(0.05))
    assert Uniform(0.5, 0.55).log_prob(0.6) == -np.inf
    assert Exponential(5).log_prob(0.2) == pytest.approx(math.log(5) - 1.0)
    assert Exponential(5).log_prob(-0.1) == -np.inf
    dist = TaskDistribution(Uniform(0.0, 0.5))
    # p(x) = p_D(r) / (2 pi r) at r = 0.25
    assert dist.log_prob(np.array([0.0, 0.25])) == pytest.approx(math.log(2.0 / (2 * math.pi * 0.25)))


def test_quarter_circle_excludes_other_quadrants():
    dist = TaskDistribution(Uniform(0.0, 0.5), theta_max=math.pi / 2)
    points = np.array([[0.3, 0.1], [0.0, 0.3], [0.3, 0.0], [-0.3, 0.1], [0.1, -0.3], [0.0, 0.0]])
    np.testing.assert_array_equal(dist.contains(points), [True, True, True, False, False, True])
    assert dist.log_prob(points[3]) == -np.inf


def test_sample_follows_the_generator():
    dist = TaskDistribution(Exponential(5))
    a = dist.sample(np.random.default_rng(3), 10)
    b = dist.sample(np.random.default_rng(3), 10)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="rng must be a numpy.random.Generator"):
        dist.sample(3, 10)
    with pytest.raises(ValueError, match="n must be a non-negative integer"):
        dist.sample(np.random.default_rng(0), -1)


@pytest.mark.parametrize("dist", DISTRIBUTIONS, ids=repr)
def test_distributions_are_immutable_picklable_and_readable(dist):
    with pytest.raises(dataclasses.FrozenInstanceError):
        dist.theta_max = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(dist.magnitude, dataclasses.fields(dist.magnitude)[0].name, 1.0)
    assert pickle.loads(pickle.dumps(dist)) == dist
    assert eval(repr(dist)) == dist  # the repr is the constructor call
    assert str(dist).startswith("D~")


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: Uniform(0.6, 0.5), "lo must be < hi"),
        (lambda: Uniform(0.5, 0.5), "lo must be < hi"),
        (lambda: Uniform(-0.1, 0.5), "lo must be >= 0"),
        (lambda: Uniform(0.0, float("nan")), "hi must be finite"),
        (lambda: Uniform("0", 1), "lo must be a real number"),
        (lambda: Exponential(-1.0), "rate must be > 0"),
        (lambda: Exponential(0.0), "rate must be > 0"),
        (lambda: Exponential(float("nan")), "rate must be finite"),
        (lambda: TaskDistribution(Uniform(0, 1), theta_max=0.0), "theta_max must satisfy 0 < theta_max <= 2\\*pi"),
        (lambda: TaskDistribution(Uniform(0, 1), theta_max=-1.0), "theta_max must satisfy"),
        (lambda: TaskDistribution(Uniform(0, 1), theta_max=7.0), "theta_max must satisfy"),
        (lambda: TaskDistribution(0.5), "magnitude must be a MagnitudeLaw"),
    ],
)
def test_bad_arguments_raise_value_errors_naming_them(make, message):
    with pytest.raises(ValueError, match=message):
        make()


finite_or_not = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10))


@given(lo=finite_or_not, hi=finite_or_not)
def test_fuzz_uniform_constructs_only_valid_laws(lo, hi):
    try:
        law = Uniform(lo, hi)
    except ValueError as e:
        assert "lo" in str(e) or "hi" in str(e)
    else:
        assert 0 <= law.lo < law.hi < math.inf


@given(rate=finite_or_not)
def test_fuzz_exponential_constructs_only_valid_laws(rate):
    try:
        law = Exponential(rate)
    except ValueError as e:
        assert "rate" in str(e)
    else:
        assert 0 < law.rate < math.inf


@given(theta_max=finite_or_not)
def test_fuzz_task_distribution_constructs_only_valid_angles(theta_max):
    try:
        dist = TaskDistribution(Uniform(0, 0.5), theta_max)
    except ValueError as e:
        assert "theta_max" in str(e)
    else:
        assert 0 < dist.theta_max <= 2 * math.pi
        assert dist.contains(dist.sample(np.random.default_rng(0), 50)).all()


def test_check_distribution_accepts_user_subclasses_and_refuses_the_rest():
    class Fixed(Distribution):
        def sample(self, rng, n):
            return np.tile([0.1, 0.2], (n, 1))

        def log_prob(self, x):
            return np.zeros(np.shape(x)[:-1])

        def contains(self, x):
            return np.ones(np.shape(x)[:-1], dtype=bool)

    class Broken(Fixed):
        def sample(self, rng, n):
            return np.zeros(n)

    fixed = Fixed()
    assert check_distribution(fixed) is fixed
    with pytest.raises(ValueError, match="task_distribution must be a shiftbench.Distribution"):
        check_distribution(Uniform(0, 0.5))
    with pytest.raises(ValueError, match=r"must return finite tasks of shape \(n, 2\)"):
        check_distribution(Broken())
