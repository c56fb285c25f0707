"""Random network distillation: the novelty of often-seen inputs falls, that of new ones stays high."""

import torch

from baselines.hyperx.rnd import RandomNetworkDistillation


def test_the_bonus_falls_where_the_agent_goes_often_and_stays_high_elsewhere():
    torch.manual_seed(0)
    rnd = RandomNetworkDistillation(3, (64, 64), 16, target_scale=10.0)
    opt = torch.optim.Adam(rnd.predictor.parameters(), lr=1e-3)
    generator = torch.Generator().manual_seed(0)
    visited = lambda n: 0.1 * torch.randn(n, 3, generator=generator)  # noqa: E731  (around the origin)
    new = torch.full((64, 3), 2.0) + 0.1 * torch.randn(64, 3, generator=generator)
    with torch.no_grad():
        before_visited, before_new = float(rnd(visited(256)).mean()), float(rnd(new).mean())
    for _ in range(300):
        loss = rnd(visited(128)).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after_visited, after_new = float(rnd(visited(256)).mean()), float(rnd(new).mean())
    assert after_visited < 0.05 * before_visited
    assert after_new > 10 * after_visited and after_new > 0.2 * before_new
    assert all(not p.requires_grad for p in rnd.target.parameters())  # the target stays fixed
