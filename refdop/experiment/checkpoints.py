"""A finished run's checkpoint, bound to its run: one writer and one check, for refdop.run
and refdop.reproduce alike.

    save(path, data)                 the .npz bytes (refdop.nn.checkpoint.checkpoint_bytes)
                                     to path, atomically, then path.sha256, its digest
    problem(path, ident, obs, A)     what is wrong with it, in words, or None when sound

A checkpoint's `extra` carries the run it belongs to (`run_identity`):

    task            "nav", "fetch" or "handover"
    algo            the algorithm's name
    seed            the run's seed
    iteration       the iteration after which the network was saved (the run's last)
    config_digest   refdop.storage.outdir.digest_of(the run's config: refdop.algorithms.
                    run_config, Config's keys and the algorithm's own parameters)

A resume trusts a finished run's checkpoint only when it is a regular file, matches the
digest recorded next to it, loads, and carries this run's identity: a checkpoint of
another seed or another sweep (even with its own sidecar) is not this run's, and is
recomputed from the seed. The sidecar is `sha256sum -c`'s format: "<hex>  <name>".
"""

from __future__ import annotations

import hashlib

from refdop.storage.outdir import digest_of


def run_identity(task: str, algo: str, seed: int, config: dict) -> dict:
    """What a run's checkpoint carries in its `extra` (module docstring)."""
    return {"task": task, "algo": algo, "seed": int(seed),
            "iteration": int(config["iterations"]), "config_digest": digest_of(config)}


def save(path: str, data: bytes) -> None:
    """Write the checkpoint's bytes, then its digest beside it (both atomically)."""
    from refdop.nn.checkpoint import record_digest
    from refdop.storage.files import write_atomic

    write_atomic(path, data)
    record_digest(path, hashlib.sha256(data).hexdigest())


def problem(path: str, ident: dict, obs_shape=None, n_actions=None) -> str | None:
    """What is wrong with the run `ident`'s checkpoint at `path`, or None when it is sound."""
    from refdop.nn.checkpoint import verify_checkpoint

    return verify_checkpoint(path, obs_shape, n_actions, expect_extra=ident)


def net_bytes(net, config: dict, ident: dict) -> bytes:
    """The checkpoint of a run's network `net`: its config and identity in the file."""
    from refdop.nn.checkpoint import checkpoint_bytes

    return checkpoint_bytes(net, config=config, extra=ident)
