"""Fakes with the exact call signatures and tensor layouts of LeRobot's pi0 and of openpi-client.

``FakePI0Policy`` reproduces LeRobot's (huggingface/lerobot, modeling_pi0.py at 00f92df):
``predict_action_chunk(batch, noise=...)`` -> ``_preprocess_images`` / language tokens /
``prepare_state`` (padded to ``max_state_dim``) -> ``model.sample_actions(images, img_masks,
lang_tokens, lang_masks, state, noise=None, num_steps=None)`` -> ``embed_prefix`` -> the prefix
forward with ``use_cache=True`` (a KV cache that grows on ``update``, like transformers'
``DynamicCache``) -> ``euler_integrate`` (``dt = -1/num_steps``, ``t = 1 + k dt`` as a float32
``(B,)`` tensor) over ``denoise_step(state, prefix_pad_masks, past_key_values, x_t, timestep)``
(which clones the cache, as 0.6.1 does, unless ``clones_cache=False``: the older behaviour) ->
output cut to ``output_features["action"].shape[0]``. The padded action channels behave as a
trained pi0's: their velocity is ``x / t`` (the flow toward a zero target), so any padded noise
ends at exactly 0. The pre/post-processors normalise the state and the actions (MEAN_STD, with
LeRobot's ``(x - mean) / (std + eps)`` and ``x * std + mean``). This module holds no test.
"""

from __future__ import annotations

import copy
import math
from types import SimpleNamespace

import torch
from torch import nn

CHUNK, MAX_ACTION, MAX_STATE, ACTION_DIM, STATE_DIM, WIDTH, IMG = 50, 32, 32, 7, 8, 16, 8


def make_att_2d_masks(pad_masks: torch.Tensor, att_masks: torch.Tensor) -> torch.Tensor:
    """LeRobot's block-causal rule: a token attends to tokens with a cumulative att id <= its own."""
    cumsum = torch.cumsum(att_masks.long(), dim=1)
    att_2d = cumsum[:, None, :] <= cumsum[:, :, None]
    return att_2d & (pad_masks[:, None, :] & pad_masks[:, :, None])


class FakeCache:
    """A per-layer key/value cache that grows on ``update`` (as transformers' ``DynamicCache``)."""

    def __init__(self) -> None:
        self.keys: list[torch.Tensor] = []
        self.values: list[torch.Tensor] = []

    def update(self, k: torch.Tensor, v: torch.Tensor, layer: int) -> tuple[torch.Tensor, torch.Tensor]:
        if layer == len(self.keys):
            self.keys.append(k)
            self.values.append(v)
        else:
            self.keys[layer] = torch.cat([self.keys[layer], k], dim=1)
            self.values[layer] = torch.cat([self.values[layer], v], dim=1)
        return self.keys[layer], self.values[layer]

    def get_seq_length(self) -> int:
        return int(self.keys[0].shape[1]) if self.keys else 0

    def batch_select_indices(self, indices: torch.Tensor) -> None:
        self.keys = [k[indices] for k in self.keys]
        self.values = [v[indices] for v in self.values]


class _Expert(nn.Module):
    """The prefix forward (fills the cache) of ``paligemma_with_expert``."""

    def __init__(self) -> None:
        super().__init__()
        self.k_proj, self.v_proj = nn.Linear(WIDTH, WIDTH), nn.Linear(WIDTH, WIDTH)

    def forward(self, attention_mask=None, position_ids=None, past_key_values=None, inputs_embeds=None,
                use_cache=None, adarms_cond=None):
        prefix = inputs_embeds[0]
        cache = FakeCache() if past_key_values is None else past_key_values
        if use_cache:
            cache.update(self.k_proj(prefix), self.v_proj(prefix), 0)
        return [torch.tanh(prefix), None], cache


class FakePI0Pytorch(nn.Module):
    def __init__(self, config: SimpleNamespace, *, clones_cache: bool = True) -> None:
        super().__init__()
        self.config, self.clones_cache = config, clones_cache
        self.image_proj = nn.Linear(3, WIDTH)
        self.lang_embed = nn.Embedding(32, WIDTH)
        self.paligemma_with_expert = _Expert()
        self.state_proj = nn.Linear(MAX_STATE, WIDTH)
        self.action_in_proj = nn.Linear(MAX_ACTION, WIDTH)
        self.time_proj = nn.Linear(WIDTH, WIDTH)
        self.q_proj, self.k_proj, self.v_proj = (nn.Linear(WIDTH, WIDTH) for _ in range(3))
        self.action_out_proj = nn.Linear(WIDTH, ACTION_DIM)
        self.call_count = 0

    def embed_prefix(self, images, img_masks, lang_tokens, lang_masks):
        embs, pad_masks = [], []
        for img, mask in zip(images, img_masks, strict=True):
            B, C, S, _ = img.shape
            patches = img.reshape(B, C, 2, S // 2, 2, S // 2).mean((3, 5)).flatten(2).transpose(1, 2)
            embs.append(self.image_proj(patches))  # (B, 4, W)
            pad_masks.append(mask[:, None].expand(B, 4))
        embs.append(self.lang_embed(lang_tokens))
        pad_masks.append(lang_masks)
        embs, pad_masks = torch.cat(embs, dim=1), torch.cat(pad_masks, dim=1)
        att_masks = torch.zeros_like(pad_masks)
        return embs, pad_masks, att_masks

    def denoise_step(self, state, prefix_pad_masks, past_key_values, x_t, timestep):
        self.call_count += 1
        if self.clones_cache:
            past_key_values = copy.deepcopy(past_key_values)
        freqs = torch.exp(torch.linspace(0.0, math.log(100.0), WIDTH // 2, dtype=torch.float64))
        arg = timestep.to(x_t.dtype)[:, None] * freqs.to(x_t.dtype)[None]
        temb = self.time_proj(torch.cat([torch.sin(arg), torch.cos(arg)], dim=1))
        suffix = torch.cat([self.state_proj(state)[:, None], self.action_in_proj(x_t) + temb[:, None]], dim=1)
        keys, values = past_key_values.update(self.k_proj(suffix), self.v_proj(suffix), 0)
        scores = self.q_proj(suffix) @ keys.transpose(1, 2) / math.sqrt(WIDTH)
        B, P = prefix_pad_masks.shape
        allowed = torch.cat([prefix_pad_masks, torch.ones(B, keys.shape[1] - P, dtype=torch.bool)], dim=1)
        scores = scores.masked_fill(~allowed[:, None, :], -1e9)
        out = torch.tanh(torch.softmax(scores, dim=-1) @ values)[:, -self.config.chunk_size:]
        real = self.action_out_proj(out)
        padded = x_t[..., ACTION_DIM:] / timestep.to(x_t.dtype)[:, None, None]  # toward a zero target
        return torch.cat([real, padded], dim=-1)

    @torch.no_grad()
    def sample_actions(self, images, img_masks, lang_tokens, lang_masks, state, noise=None, num_steps=None,
                       **kwargs):
        num_steps = num_steps or self.config.num_inference_steps
        if noise is None:
            noise = torch.randn(state.shape[0], self.config.chunk_size, self.config.max_action_dim)
        prefix_embs, prefix_pad_masks, prefix_att_masks = self.embed_prefix(images, img_masks, lang_tokens,
                                                                            lang_masks)
        att_2d = make_att_2d_masks(prefix_pad_masks, prefix_att_masks)
        _, past_key_values = self.paligemma_with_expert.forward(
            attention_mask=att_2d, position_ids=torch.cumsum(prefix_pad_masks, dim=1) - 1,
            past_key_values=None, inputs_embeds=[prefix_embs, None], use_cache=True,
        )
        dt = -1.0 / num_steps  # lerobot.policies.common.flow_matching.euler_integrate
        x_t = noise
        for step in range(num_steps):
            time = 1.0 + step * dt
            time_tensor = torch.tensor(time, dtype=torch.float32).expand(noise.shape[0])
            v_t = self._denoise(state, prefix_pad_masks, past_key_values, x_t, time_tensor)
            x_t = x_t + dt * v_t
        return x_t

    def _denoise(self, state, prefix_pad_masks, past_key_values, x_t, timestep):
        return self.denoise_step(state=state, prefix_pad_masks=prefix_pad_masks,
                                 past_key_values=past_key_values, x_t=x_t, timestep=timestep)


class FakePI05Pytorch(FakePI0Pytorch):
    """pi05's and smolvla's step: ``denoise_step(prefix_pad_masks, past_key_values, x_t, timestep)``,
    no ``state`` argument (pi05 tokenises the state into the prefix; smolvla embeds it there), called
    positionally as ``modeling_smolvla.py`` does. The state here is the fake's zero row."""

    def denoise_step(self, prefix_pad_masks, past_key_values, x_t, timestep):
        state = torch.zeros(prefix_pad_masks.shape[0], MAX_STATE, dtype=x_t.dtype)
        return super().denoise_step(state, prefix_pad_masks, past_key_values, x_t, timestep)

    def _denoise(self, state, prefix_pad_masks, past_key_values, x_t, timestep):
        return self.denoise_step(prefix_pad_masks, past_key_values, x_t, timestep)


class FakePI0Policy(nn.Module):
    """``PI0Policy``'s inference surface (see the module docstring)."""

    def __init__(self, *, seed: int = 0, clones_cache: bool = True, model_cls: type = FakePI0Pytorch) -> None:
        super().__init__()
        self.config = SimpleNamespace(
            chunk_size=CHUNK, max_action_dim=MAX_ACTION, max_state_dim=MAX_STATE, num_inference_steps=10,
            n_action_steps=CHUNK, image_features=["observation.images.base"],
            output_features={"action": SimpleNamespace(shape=(ACTION_DIM,))},
        )
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.model = model_cls(self.config, clones_cache=clones_cache)
            for p in self.model.parameters():
                p.data.mul_(2.2)

    def _preprocess_images(self, batch):
        images, masks = [], []
        for key in self.config.image_features:
            img = batch[key].to(self.model.state_proj.weight.dtype)
            images.append(img * 2.0 - 1.0)
            masks.append(torch.ones(img.shape[0], dtype=torch.bool))
        return images, masks

    def prepare_state(self, batch):
        state = batch["observation.state"]
        return torch.nn.functional.pad(state, (0, self.config.max_state_dim - state.shape[-1]))

    @torch.no_grad()
    def predict_action_chunk(self, batch, **kwargs):
        self.eval()
        images, img_masks = self._preprocess_images(batch)
        lang_tokens = batch["observation.language.tokens"]
        lang_masks = batch["observation.language.attention_mask"]
        state = self.prepare_state(batch)
        actions = self.model.sample_actions(images, img_masks, lang_tokens, lang_masks, state, **kwargs)
        return actions[:, :, : self.config.output_features["action"].shape[0]]


class FakeUnnormalizer:
    """``UnnormalizerProcessorStep``'s MEAN_STD action transform (LeRobot's eps placement)."""

    def __init__(self, mean: torch.Tensor, std: torch.Tensor, eps: float = 1e-8) -> None:
        self.mean, self.std, self.eps = mean, std, eps

    def _normalize_action(self, action: torch.Tensor, inverse: bool) -> torch.Tensor:
        mean, std = self.mean.to(action), self.std.to(action)
        return action * std + mean if inverse else (action - mean) / (std + self.eps)


class FakePipeline:
    """A ``PolicyProcessorPipeline``: ``steps`` and a call that applies them to an action tensor."""

    def __init__(self, *steps) -> None:
        self.steps = list(steps)

    def __call__(self, action: torch.Tensor) -> torch.Tensor:
        for step in self.steps:
            action = step._normalize_action(action, inverse=True)
        return action


ACTION_MEAN = torch.linspace(-0.5, 0.5, ACTION_DIM, dtype=torch.float64)
ACTION_STD = torch.linspace(0.1, 0.9, ACTION_DIM, dtype=torch.float64)


def make_preprocessor(dtype: torch.dtype = torch.float64):
    """``obs -> batch``: adds the batch dim when needed, tokenises the task, normalises the state."""

    def pre(obs):
        state = torch.as_tensor(obs["state"], dtype=dtype)
        image = torch.as_tensor(obs["image"], dtype=dtype)
        if state.ndim == 1:
            state, image = state[None], image[None]
        tokens = torch.tensor([[ord(c) % 32 for c in obs["task"][:6].ljust(6)]]).expand(state.shape[0], -1)
        return {
            "observation.state": (state - 0.1) / 2.0,
            "observation.images.base": image,
            "observation.language.tokens": tokens,
            "observation.language.attention_mask": torch.ones_like(tokens, dtype=torch.bool),
        }

    return pre


def make_obs(batch: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {"state": torch.randn(batch, STATE_DIM, generator=g, dtype=torch.float64),
            "image": torch.rand(batch, 3, IMG, IMG, generator=g, dtype=torch.float64), "task": "pick up"}


class FakeOpenPIClient:
    """openpi's ``Policy.infer(obs, *, noise=None) -> {"actions": (H, A), ...}`` for one unbatched
    observation, over a deterministic toy flow (``noise`` (H, 32) padded, as openpi's)."""

    def __init__(self, horizon: int = 10, action_dim: int = 7, model_dim: int = 32) -> None:
        self.horizon, self.action_dim, self.model_dim = horizon, action_dim, model_dim
        self.calls: list[dict] = []

    def infer(self, obs: dict, *, noise=None) -> dict:
        self.calls.append({"obs": obs, "noise": noise})
        import numpy as np

        if noise is None:
            noise = np.random.default_rng(len(self.calls)).standard_normal((self.horizon, self.model_dim))
        noise = np.asarray(noise, np.float64)
        assert noise.shape == (self.horizon, self.model_dim), noise.shape
        state = np.asarray(obs["observation/state"], np.float64)
        x = noise
        for _ in range(10):  # t from 1 to 0, v = tanh(x) + state mean
            x = x - 0.1 * (np.tanh(x) + state.mean())
        return {"actions": x[:, : self.action_dim], "policy_timing": {"infer_ms": 1.0}}


class FakeStockClient(FakeOpenPIClient):
    """openpi-client 0.1's ``WebsocketClientPolicy.infer(obs)``: no noise keyword."""

    def infer(self, obs: dict) -> dict:  # noqa: D102
        obs = dict(obs)
        return super().infer(obs, noise=obs.pop("noise", None))
