"""Saved policies: a trained policy as a self-contained folder, loaded back without any
training code.

``save_policy`` writes, for one run::

    policy.json        format, the environment and its spaces, the network description
                       (the learner's settings and its parameter shapes), the observation
                       normaliser's statistics
    params.npz         every array of the learner state at the end, by its pytree path
    greedy.jaxexport   the greedy policy  obs[B, *obs_shape] -> action[B, *act_shape]
    sample.jaxexport   the sampling policy (key_data[2] uint32, obs[B, ...]) -> action[B, ...]
    pgjax-manifest.json  the size and SHA-256 of each file above, written last

``load_policy`` verifies every file against the manifest before it reads one, names the
file that differs, and opens only plain names inside the folder (never a link).

The two ``.jaxexport`` files are ``jax.export`` serialisations (StableHLO with a symbolic
batch size, for CPU and, where it lowers, CUDA) of exactly what the learner computes when
it acts: observation normalisation, the network, the distribution's mode or a sample, and
the map into the environment's action space. ``load_policy`` needs only JAX and NumPy.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.envs.spaces import Box, Discrete
from pgjax.export import MemoryPolicy, memory_policy_action, policy_action
from pgjax.integrity import (
    IntegrityError,
    has_manifest,
    no_links,
    plain_name,
    verify_manifest,
    write_manifest,
)
from pgjax.types import Array, Learner, PRNGKey
from pgjax.writers import atomic_open, json_safe, write_json

POLICY_FORMAT = 2  # 2: with a manifest; 1 (read, unverified): before manifests
PLATFORMS = ("cpu", "cuda")


def space_json(space: Discrete | Box) -> dict[str, Any]:
    """A space as JSON: ``{"type": "Discrete", "n"}`` or ``{"type": "Box", "shape",
    "dtype", "low", "high"}`` (bounds as nested lists, infinities as null)."""
    if isinstance(space, Discrete):
        return {"type": "Discrete", "n": int(space.n)}
    low, high = space._bounds()
    return {"type": "Box", "shape": list(space.shape), "dtype": str(np.dtype(space.dtype)),
            "low": json_safe(np.asarray(low, np.float64)),
            "high": json_safe(np.asarray(high, np.float64))}


def _normalisers(learner: Learner, state: Any) -> list[dict[str, Any]]:
    """The observation statistics the learner declares (``Learner.observation_stats``):
    ``[{"mean", "var"}]``, empty for a policy that does not normalise."""
    if learner.observation_stats is None:
        return []
    stats = learner.observation_stats(state)
    return [{"mean": json_safe(np.asarray(stats.mean)), "var": json_safe(np.asarray(stats.var))}]


def _act_fns(learner: Learner, state: Any) -> tuple[Any, Any]:
    if learner.distribution is None:
        raise ValueError("this learner does not expose its policy distribution, so its "
                         "policy cannot be saved")

    def greedy(obs: Array) -> Array:
        return policy_action(learner, state, obs, True)

    def sample(key_data: Array, obs: Array) -> Array:
        return policy_action(learner, state, obs, False, jax.random.wrap_key_data(key_data))

    return greedy, sample


def _memory_act_fns(learner: Learner, state: Any) -> tuple[Any, Any]:
    def greedy(obs: Array, memory: Any) -> tuple[Array, Any]:
        return memory_policy_action(learner, state, obs, memory, True)

    def sample(key_data: Array, obs: Array, memory: Any) -> tuple[Array, Any]:
        return memory_policy_action(learner, state, obs, memory, False,
                                    jax.random.wrap_key_data(key_data))

    return greedy, sample


def _export(fn: Any, *args: Any) -> bytes:
    from jax import export

    for platforms in (PLATFORMS, ("cpu",)):
        try:
            return bytes(export.export(jax.jit(fn), platforms=platforms)(*args).serialize())
        except Exception:  # a platform that does not lower: CPU only
            if platforms == ("cpu",):
                raise
    raise AssertionError("unreachable")


def save_policy(path: str | Path, learner: Learner, state: Any,
                description: Mapping[str, Any] | None = None) -> Path:
    """Write the policy of one run's learner ``state`` to the folder ``path``.

    Args:
        path: the folder (created; its files are replaced).
        learner: the learner the state belongs to (its ``spec`` gives the spaces).
        state: one run's learner state (no run axis).
        description: what else to record (environment name and options, algorithm,
            settings), JSON-serialisable.

    Returns:
        The folder.
    """
    if learner.spec is None:
        raise ValueError("this learner was built without an EnvSpec, so its spaces are unknown")
    obs_space, act_space = learner.spec.observation_space, learner.spec.action_space
    folder = Path(path)
    for part in (folder, *folder.parents[:2]):  # the folder, policy/ and the run folder
        if part.is_symlink():
            raise IntegrityError(f"{str(part)!r} is a symbolic link; a policy is saved only "
                                 "into a real folder: remove it")
    folder.mkdir(parents=True, exist_ok=True)
    no_links(folder)
    from jax import export

    batch = export.symbolic_shape("b")
    obs = jax.ShapeDtypeStruct((*batch, *obs_space.shape), np.dtype(obs_space.dtype))
    key_data = jax.ShapeDtypeStruct((2,), np.uint32)
    memory_info: list[dict[str, Any]] | None = None
    if learner.initial_memory is None:
        greedy, sample = _act_fns(learner, state)
        blobs = {"greedy.jaxexport": _export(greedy, obs),
                 "sample.jaxexport": _export(sample, key_data, obs)}
    else:  # (obs[b], memory[b]) -> (action[b], memory[b]), one batch size for both
        leaves, tree = jax.tree.flatten(jax.eval_shape(lambda: learner.initial_memory(1)))
        memory = jax.tree.unflatten(tree, [jax.ShapeDtypeStruct((*batch, *x.shape[1:]),
                                                                x.dtype) for x in leaves])
        memory_info = [{"shape": list(x.shape[1:]), "dtype": str(np.dtype(x.dtype))}
                       for x in leaves]
        greedy_m, sample_m = _memory_act_fns(learner, state)
        blobs = {"greedy.jaxexport": _export(greedy_m, obs, memory),
                 "sample.jaxexport": _export(sample_m, key_data, obs, memory)}
    for name, blob in blobs.items():
        with atomic_open(folder / name, binary=True) as f:  # a fresh file, never one that is
            f.write(blob)  # there already (a hard link to elsewhere)
    paths = jax.tree_util.tree_flatten_with_path(state)[0]
    arrays = {jax.tree_util.keystr(p): np.asarray(jax.random.key_data(x)
                                                  if jnp.issubdtype(x.dtype,
                                                                    jax.dtypes.prng_key)
                                                  else x)
              for p, x in paths}
    with atomic_open(folder / "params.npz", binary=True) as f:
        np.savez(f, **arrays)  # type: ignore[arg-type]
    info = {
        "format": POLICY_FORMAT,
        "observation_space": space_json(obs_space),
        "action_space": space_json(act_space),
        "observation_normalizer": _normalisers(learner, state),
        "parameters": {k: list(v.shape) for k, v in arrays.items()},
        **({"memory": memory_info} if memory_info is not None else {}),
        "files": {"greedy": "greedy.jaxexport", "sample": "sample.jaxexport",
                  "params": "params.npz"},
        **dict(description or {}),
    }
    write_json(folder / "policy.json", info)
    write_manifest(folder)
    return folder


def policy_folder(path: str | Path, run: int = 0) -> Path:
    """The folder of one saved policy: ``path`` itself when it holds ``policy.json``, else
    ``path/policy/run-<run>`` (a run folder) or ``path/run-<run>``.

    Raises:
        ValueError: no saved policy there.
    """
    base = Path(path)
    for candidate in (base, base / "policy" / f"run-{run}", base / f"run-{run}"):
        if (candidate / "policy.json").is_file():
            for part in (candidate, *candidate.parents):
                if part == base.parent:
                    break
                if part.is_symlink():
                    raise IntegrityError(f"{str(part)!r} is a symbolic link; a saved policy "
                                         "is read only from a real folder")
            return candidate
    if (base / "policy").is_dir() or base.name == "policy":
        runs = sorted(p.name for p in (base / "policy" if (base / "policy").is_dir()
                                       else base).glob("run-*"))
        raise ValueError(f"{str(base)!r} has no saved policy of run {run}; it has "
                         f"{', '.join(runs) or 'none'}")
    raise ValueError(f"{str(base)!r} holds no saved policy (no policy.json, no "
                     "policy/run-N/policy.json): train with out=... (pgjax train --out) to "
                     "save one")


class LoadedPolicy:
    """A saved policy: ``policy(obs, key=None) -> action``; one with memory (recurrent):
    ``policy(obs, key=None, memory=None) -> (action, memory)``, ``memory=None`` at an
    episode's start (``has_memory``, ``initial_memory``).

    ``obs`` is one observation ``[*obs_shape]`` or a batch ``[B, *obs_shape]``; the action
    has the same leading shape. NumPy (or list) input gives NumPy output, JAX input JAX
    output (usable inside ``jax.jit``). Greedy policies ignore ``key``; sampling ones need
    it (a ``jax.random.key`` or its raw ``uint32[2]`` data).

    Attributes:
        greedy: whether it acts with the distribution's mode.
        info: the contents of ``policy.json``.
        observation_space, action_space: the spaces as ``policy.json`` describes them.
        path: the policy's folder.
    """

    def __init__(self, path: Path, greedy: bool = True):
        from jax import export

        self.path = path
        self.greedy = bool(greedy)
        verified = has_manifest(path)
        if verified:
            verify_manifest(path, strict=False)  # pgjax eval may add its eval.json
        else:
            no_links(path)
        try:
            self.info: dict[str, Any] = json.loads((path / "policy.json").read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"{str(path / 'policy.json')!r} cannot be read: {exc}") from exc
        fmt = self.info.get("format") if isinstance(self.info, dict) else None
        if fmt not in (1, POLICY_FORMAT):
            raise ValueError(f"{str(path)!r} holds a policy of format {fmt!r}; this pgjax "
                             f"reads formats 1 and {POLICY_FORMAT}")
        if fmt == POLICY_FORMAT and not verified:
            raise IntegrityError(f"{str(path)!r} has no pgjax-manifest.json: the policy was "
                                 "not saved to the end, or its manifest was removed")
        self.observation_space = self.info["observation_space"]
        self.action_space = self.info["action_space"]
        files = self.info.get("files")
        if not isinstance(files, dict):
            raise ValueError(f"{str(path / 'policy.json')!r} has no table of files")
        self._files = {k: plain_name(files.get(k), f"policy.json's files.{k}")
                       for k in ("greedy", "sample", "params")}
        program = path / self._files["greedy" if greedy else "sample"]
        try:
            self._exported = export.deserialize(bytearray(program.read_bytes()))
        except Exception as exc:  # a cut-off or damaged program of an unverified policy
            raise ValueError(f"{str(program)!r} cannot be read as a jax.export program "
                             f"({type(exc).__name__}: {exc}); save the policy again") from exc
        self._obs_shape = tuple(self.observation_space.get("shape", ()))
        self._obs_dtype = np.dtype(self.observation_space.get(
            "dtype", "int32" if self.observation_space["type"] == "Discrete" else "float32"))
        self._call = jax.jit(self._exported.call)
        self._memory: MemoryPolicy | None = None
        if self.info.get("memory") is not None:
            self._memory = self._memory_policy(self.info["memory"])

    def _memory_policy(self, described: Any) -> MemoryPolicy:
        """The ``MemoryPolicy`` over the exported program of a policy with memory (its
        memory's structure from the program's inputs, its leaves from policy.json)."""
        in_tree = self._exported.in_tree
        count = in_tree.num_leaves  # type: ignore[attr-defined]
        args, _ = jax.tree.unflatten(in_tree, [None] * count)
        tree = jax.tree.structure(args[-1], is_leaf=lambda x: x is None)
        leaves = [jax.ShapeDtypeStruct(tuple(d["shape"]), np.dtype(d["dtype"]))
                  for d in described]
        if len(leaves) != tree.num_leaves:  # type: ignore[attr-defined]
            raise ValueError(f"{str(self.path / 'policy.json')!r} describes {len(leaves)} "
                             "memory arrays; its program takes "
                             f"{tree.num_leaves}")  # type: ignore[attr-defined]
        call = self._call

        def run(key_data: Any, obs: Any, memory: Any) -> tuple[Any, Any]:
            return call(obs, memory) if key_data is None else call(key_data, obs, memory)

        return MemoryPolicy(run, leaves, tree, self._obs_shape, self._obs_dtype, self.greedy)

    @property
    def has_memory(self) -> bool:
        """Whether the policy has memory: then ``policy(obs, key=None, memory=None) ->
        (action, memory)``."""
        return self._memory is not None

    def initial_memory(self, batch: int | None = None) -> Any:
        """The memory at an episode's start (zeros), for one observation or ``batch``."""
        if self._memory is None:
            raise ValueError("this policy has no memory")
        return self._memory.initial_memory(batch)

    def __call__(self, obs: Any, key: PRNGKey | Any = None, memory: Any = None) -> Any:
        if self._memory is not None:
            return self._memory(obs, key, memory)
        is_jax = isinstance(obs, jax.Array)  # tracers are jax.Arrays too
        x = obs if is_jax else np.asarray(obs, self._obs_dtype)
        single = x.ndim == len(self._obs_shape)
        if x.ndim not in (len(self._obs_shape), len(self._obs_shape) + 1) \
                or tuple(x.shape[x.ndim - len(self._obs_shape):]) != self._obs_shape:
            raise ValueError(f"obs of shape {tuple(x.shape)} is not allowed: this policy "
                             f"takes one observation {self._obs_shape} or a batch "
                             f"[B, {', '.join(map(str, self._obs_shape))}]")
        if single:
            x = x[None]
        if self.greedy:
            out = self._call(x)
        else:
            if key is None:
                raise ValueError("a sampling policy (greedy=False) needs key=")
            is_key = hasattr(key, "dtype") and jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
            data = jax.random.key_data(key) if is_key else jnp.asarray(key, jnp.uint32)
            out = self._call(data, x)
        if single:
            out = out[0]
        return out if is_jax else np.asarray(out)

    def params(self) -> dict[str, np.ndarray]:
        """The learner state's arrays by pytree path (from ``params.npz``)."""
        with np.load(self.path / self._files["params"]) as data:
            return {k: data[k] for k in data.files}

    def __repr__(self) -> str:
        return (f"LoadedPolicy({self.info.get('algo', '?')} on {self.info.get('env', '?')}, "
                f"{'greedy' if self.greedy else 'sampled'}, {str(self.path)!r})")


def load_policy(path: str | Path, run: int = 0, greedy: bool = True) -> LoadedPolicy:
    """Load a saved policy: a run folder (its ``policy/run-<run>``) or a policy folder.

    Args:
        path: the run folder or the policy folder.
        run: which run of a several-run folder (seeds x configurations).
        greedy: act with the distribution's mode; false samples (then pass ``key=``).

    Returns:
        A ``LoadedPolicy``, ``policy(obs[B, *obs_shape] or [*obs_shape]) -> action``.

    Raises:
        ValueError: no saved policy there, or of an unknown format.
    """
    return LoadedPolicy(policy_folder(path, run), greedy)


def evaluate_policy(policy: LoadedPolicy, env: Any, params: Any = None, *,
                    num_episodes: int = 100, seed: int = 0, max_steps: int | None = None
                    ) -> np.ndarray:
    """Returns of ``num_episodes`` episodes of a loaded policy in a pgjax environment, in
    parallel from fresh resets (``jax.random.key(seed)``, the same episodes as
    ``Result.evaluate(seed=seed)`` and ``Trainer.evaluate``).

    Args:
        policy: a ``LoadedPolicy`` (greedy or sampling).
        env: an ``Environment``.
        params: its params (``None``: its defaults).
        num_episodes: episodes.
        seed: PRNG seed of the resets (and of the sampled actions).
        max_steps: the cut of each episode (``None``: the time limit, else 1000).

    Returns:
        ``[num_episodes]`` undiscounted returns.
    """
    from pgjax.rollout import run_episodes
    from pgjax.spec import check_seed

    check_seed(seed)
    params = env.default_params if params is None else params
    cut = int(max_steps or env.max_episode_steps or 1000)

    def act_fn(k: PRNGKey, obs: Array, *memory: Any) -> Any:
        logp = jnp.zeros(obs.shape[:1], jnp.float32)
        if policy.has_memory:
            action, new = policy(obs, None if policy.greedy else k, memory[0])
            return action, logp, new
        action = policy(obs, k) if not policy.greedy else policy(obs)
        return action, logp

    def first_memory(n: int) -> Any:
        return jax.tree.map(jnp.asarray, policy.initial_memory(n))

    initial = first_memory if policy.has_memory else None
    run = jax.jit(lambda key: run_episodes(key, env, params, act_fn, int(num_episodes), cut,
                                           None, initial)[0])
    return np.asarray(run(jax.random.key(int(seed))))


def evaluate_in_gymnasium(policy: LoadedPolicy, env_id: str, *, num_episodes: int = 100,
                          seed: int = 0, max_steps: int | None = None) -> np.ndarray:
    """Returns of ``num_episodes`` episodes of a loaded policy in gymnasium's own
    environment ``env_id`` (``gymnasium.make``; episode ``i`` resets with ``seed + i``),
    one observation at a time.

    Raises:
        ValueError: an unknown id, or spaces that do not fit the policy's.
    """
    import gymnasium

    try:
        env = gymnasium.make(env_id, max_episode_steps=max_steps) if max_steps \
            else gymnasium.make(env_id)
    except gymnasium.error.Error as exc:
        raise ValueError(f"--gymnasium {env_id!r}: {exc}") from exc
    obs_shape = tuple(env.observation_space.shape or ())
    if obs_shape != tuple(policy.observation_space.get("shape", ())):
        raise ValueError(f"gymnasium's {env_id} has observations of shape {obs_shape}; the "
                         f"policy takes {tuple(policy.observation_space.get('shape', ()))}")
    key = jax.random.key(int(seed))
    returns = []
    try:
        for episode in range(int(num_episodes)):
            obs, _ = env.reset(seed=int(seed) + episode)
            total, done, memory = 0.0, False, None
            while not done:
                k = None
                if not policy.greedy:
                    key, k = jax.random.split(key)
                if policy.has_memory:
                    action, memory = policy(obs, k, memory)
                else:
                    action = policy(obs) if k is None else policy(obs, k)
                action = action.item() if np.ndim(action) == 0 else action
                obs, reward, terminated, truncated, _ = env.step(action)
                total += float(reward)
                done = bool(terminated or truncated)
            returns.append(total)
    finally:
        env.close()
    return np.asarray(returns, np.float64)


__all__ = ["LoadedPolicy", "evaluate_in_gymnasium", "evaluate_policy", "load_policy",
           "policy_folder", "save_policy", "space_json"]
