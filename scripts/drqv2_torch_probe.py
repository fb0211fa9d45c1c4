#!/usr/bin/env python3
"""The corner-pinning probe in PyTorch: DrQ-v2 updates on episodes exported by
`cargo run --release --example pinning_probe -- RUN_DIR --export DIR`, printing the fraction of the
actor's mean components tanh(mu) at |.| >= 0.99 over the batch (`actor_mean_saturated`), as the
Rust probe does on the same episodes.

A small PyTorch DrQ-v2 learner written for this probe from the DrQ-v2 paper (Yarats et al. 2021,
arXiv:2107.09645) and its public `drqv2.py` defaults: 4 convs (32 filters, the first stride 2),
trunks Linear -> LayerNorm -> tanh to 50 features, MLPs of 1024, the actor's tanh mean with a fixed
std and noise clipped at 0.3 (clamped to the box with a straight-through gradient), a double-Q
critic with a target network (tau 0.01), random shifts of 4 pixels, Adam at lr 1e-4, the encoder
trained by the critic only. Episodes are sampled as DrQ-v2's replay does: 3 stacked frames (the
first frame repeated before step 0), the n-step discounted return of the stored rewards.

Usage:
  python scripts/drqv2_torch_probe.py DIR --updates 300 --every 10 --seed 0 --std 0.982 --csv out.csv
"""
import argparse
import json
import os

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F


def orthogonal_init(m):
    if isinstance(m, nn.Linear):
        nn.init.orthogonal_(m.weight.data)
        m.bias.data.fill_(0.0)
    elif isinstance(m, nn.Conv2d):
        nn.init.orthogonal_(m.weight.data, nn.init.calculate_gain("relu"))
        m.bias.data.fill_(0.0)


def random_shift(x, pad=4):
    """Each image shifted by a whole number of pixels in [-pad, pad], borders replicated."""
    n, _, h, w = x.shape
    x = F.pad(x, (pad, pad, pad, pad), mode="replicate")
    eps = 1.0 / (h + 2 * pad)
    line = torch.linspace(-1.0 + eps, 1.0 - eps, h + 2 * pad)[:h]
    base = torch.stack(torch.meshgrid(line, line, indexing="xy"), dim=-1).unsqueeze(0).repeat(n, 1, 1, 1)
    shift = torch.randint(0, 2 * pad + 1, (n, 1, 1, 2)).float() * 2.0 / (h + 2 * pad)
    return F.grid_sample(x, base + shift, padding_mode="zeros", align_corners=False)


def mlp(inp, hidden, out):
    return nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, out))


class Encoder(nn.Module):
    def __init__(self, channels):
        super().__init__()
        layers = [nn.Conv2d(channels, 32, 3, stride=2), nn.ReLU()]
        for _ in range(3):
            layers += [nn.Conv2d(32, 32, 3, stride=1), nn.ReLU()]
        self.net = nn.Sequential(*layers)
        self.repr_dim = 32 * 35 * 35
        self.apply(orthogonal_init)

    def forward(self, obs):
        return self.net(obs / 255.0 - 0.5).flatten(1)


class Actor(nn.Module):
    def __init__(self, repr_dim, action_dim):
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(repr_dim, 50), nn.LayerNorm(50), nn.Tanh())
        self.policy = mlp(50, 1024, action_dim)
        self.apply(orthogonal_init)

    def forward(self, h):
        return torch.tanh(self.policy(self.trunk(h)))


class Critic(nn.Module):
    def __init__(self, repr_dim, action_dim):
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(repr_dim, 50), nn.LayerNorm(50), nn.Tanh())
        self.q1 = mlp(50 + action_dim, 1024, 1)
        self.q2 = mlp(50 + action_dim, 1024, 1)
        self.apply(orthogonal_init)

    def forward(self, h, a):
        z = torch.cat([self.trunk(h), a], dim=-1)
        return self.q1(z), self.q2(z)


def sample(mu, std, clip=0.3, eps=1e-6):
    """DrQ-v2's truncated-normal sample: mu + clip(std * N(0, 1)), clamped into the box with the
    clamp's gradient taken as the identity."""
    x = mu + torch.clamp(torch.randn_like(mu) * std, -clip, clip)
    return x - x.detach() + torch.clamp(x, -1.0 + eps, 1.0 - eps).detach()


class Replay:
    def __init__(self, directory):
        meta = json.load(open(os.path.join(directory, "episodes.json")))
        e, t, h, w = meta["episodes"], meta["steps"], meta["height"], meta["width"]
        self.frames = np.fromfile(os.path.join(directory, "frames.u8"), dtype=np.uint8).reshape(e, t + 1, 3, h, w)
        self.actions = np.asarray(meta["actions"], dtype=np.float32)
        self.rewards = np.asarray(meta["rewards"], dtype=np.float32)
        self.discounts = np.asarray(meta["discounts"], dtype=np.float32)
        self.nstep, self.gamma, self.steps = meta["nstep"], meta["discount"], t

    def stack(self, e, t, k=3):
        return np.concatenate([self.frames[e, max(t - i, 0)] for i in reversed(range(k))], axis=0)

    def sample(self, batch, rng):
        obs, act, rew, disc, nxt = [], [], [], [], []
        for _ in range(batch):
            e = rng.integers(len(self.frames))
            t = rng.integers(0, self.steps - self.nstep + 1)  # obs at step t, action of step t + 1
            r, d = 0.0, 1.0
            for k in range(self.nstep):
                r += d * self.rewards[e, t + 1 + k]
                d *= self.discounts[e, t + 1 + k] * self.gamma
            obs.append(self.stack(e, t))
            act.append(self.actions[e, t + 1])
            rew.append(r)
            disc.append(d)
            nxt.append(self.stack(e, t + self.nstep))
        f = lambda x: torch.as_tensor(np.stack(x))
        return f(obs).float(), f(act), f(rew).unsqueeze(1), f(disc).unsqueeze(1), f(nxt).float()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("directory")
    ap.add_argument("--updates", type=int, default=300)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--std", type=float, default=0.982, help="the exploration std (linear(1.0,0.1,100000) at step 2000)")
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--csv")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    replay = Replay(a.directory)
    action_dim = replay.actions.shape[-1]
    encoder = Encoder(9)
    actor, critic = Actor(encoder.repr_dim, action_dim), Critic(encoder.repr_dim, action_dim)
    target = Critic(encoder.repr_dim, action_dim)
    target.load_state_dict(critic.state_dict())
    opts = [torch.optim.Adam(m.parameters(), lr=a.lr) for m in (encoder, actor, critic)]
    enc_opt, actor_opt, critic_opt = opts
    out = open(a.csv, "w") if a.csv else None
    header = "update,critic_target_q,critic_q1,critic_loss,actor_loss,actor_mean_saturated,actor_mean_abs,dq_da_abs"
    print(header)
    if out:
        print(header, file=out)
    for update in range(1, a.updates + 1):
        obs, action, reward, discount, next_obs = replay.sample(a.batch, rng)
        obs, next_obs = random_shift(obs), random_shift(next_obs)
        h = encoder(obs)
        with torch.no_grad():
            next_h = encoder(next_obs)
            tq1, tq2 = target(next_h, sample(actor(next_h), a.std))
            target_q = reward + discount * torch.min(tq1, tq2)
        q1, q2 = critic(h, action)
        critic_loss = F.mse_loss(q1, target_q) + F.mse_loss(q2, target_q)
        enc_opt.zero_grad()
        critic_opt.zero_grad()
        critic_loss.backward()
        critic_opt.step()
        enc_opt.step()
        mu = actor(h.detach())
        pi = sample(mu, a.std)
        aq1, aq2 = critic(h.detach(), pi)
        actor_loss = -torch.min(aq1, aq2).mean()
        actor_opt.zero_grad()
        # The critic's slope along the action at the actor's sample: what pulls the mean.
        (dq_da,) = torch.autograd.grad(actor_loss, pi, retain_graph=True)
        actor_loss.backward()
        actor_opt.step()
        with torch.no_grad():
            for p, tp in zip(critic.parameters(), target.parameters()):
                tp.lerp_(p, 0.01)
        if update % a.every == 0 or update == 1:
            m = mu.detach().abs()
            row = [update, target_q.mean().item(), q1.mean().item(), critic_loss.item(), actor_loss.item(),
                   (m >= 0.99).float().mean().item(), m.mean().item(), (dq_da * a.batch).abs().mean().item()]
            line = ",".join([str(row[0])] + [f"{v:.5f}" for v in row[1:]])
            print(line, flush=True)
            if out:
                print(line, file=out, flush=True)


if __name__ == "__main__":
    main()
