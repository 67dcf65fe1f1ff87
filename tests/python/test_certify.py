"""`falsify --certify`: the certificate's bound against an independent arbitrary-precision
computation (mpmath, installed with PyTorch's sympy): the exact one-sided Clopper–Pearson upper
bound, the p at which P(X ≤ k) = δ for X ~ Binomial(N, p)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import mpmath
import pytest

from funnelbot import _core

#: A funnel closing at 4 /s: part of the default box breaches it within 1.5 s.
PLANTED = ["--preset", "paper-exp-sine-pcc", "--set", "sim.duration=1.5", "--set", "funnel.decay=[4, 4]"]


def clopper_pearson_upper(k: int, n: int, delta: float) -> float:
    """The p with Σ_{i ≤ k} C(n, i) p^i (1 − p)^{n − i} = δ, by mpmath's root finder at 50 digits."""
    mpmath.mp.dps = 50
    if k >= n:
        return 1.0
    tail = lambda p: mpmath.betainc(n - k, k + 1, 0, 1 - p, regularized=True) - delta  # noqa: E731
    return float(mpmath.findroot(tail, (mpmath.mpf(0), mpmath.mpf(1)), solver="bisect", tol=1e-40))


@pytest.mark.parametrize(("epsilon", "delta", "seed"), [(0.05, 1e-3, 4), (0.1, 1e-6, 1)])
def test_the_certificates_bound_is_the_exact_clopper_pearson_bound(tmp_path: Path, epsilon, delta, seed) -> None:
    args = ["falsify", *PLANTED, "--certify", "--epsilon", str(epsilon), "--delta", str(delta)]
    code = _core.falsify_main([*args, "--seed", str(seed), "--out", str(tmp_path)])
    c = json.loads((tmp_path / "certificate.json").read_text())
    n, k = c["draws"], c["failures"]
    assert n == math.ceil(math.log(1 / delta) / epsilon)
    assert k == len(c["counterexamples"]) and k > 0
    expected = clopper_pearson_upper(k, n, delta)
    assert c["breach_probability_bound"] == pytest.approx(expected, rel=1e-9)
    assert code == (0 if c["breach_probability_bound"] <= epsilon else 3)


def test_no_failure_gives_the_closed_form_and_certifies(tmp_path: Path) -> None:
    box = tmp_path / "box.toml"
    box.write_text("payload = [0.0, 0.01]\n")  # the rest of the default box; the paper's gains hold it for 0.5 s
    args = ["falsify", "--preset", "paper-exp-sine-pcc", "--set", "sim.duration=0.5", "--uncertainty", str(box)]
    code = _core.falsify_main([*args, "--certify", "--epsilon", "0.1", "--delta", "0.01", "--out", str(tmp_path)])
    c = json.loads((tmp_path / "certificate.json").read_text())
    assert c["failures"] == 0, c["statement"]
    assert code == 0 and c["certified"]
    assert c["breach_probability_bound"] == pytest.approx(1 - 0.01 ** (1 / c["draws"]), rel=1e-12)
    assert c["breach_probability_bound"] == pytest.approx(clopper_pearson_upper(0, c["draws"], 0.01), rel=1e-9)
