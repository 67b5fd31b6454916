"""``--query disagreement``: ask first where an ensemble of reward models trained on the labels so far disagrees.

A background thread refits an ensemble :class:`~sb3_cpl.PreferenceRewardModel` on the store's labels of each data
file every ``refit_every`` new labels, and sets each open query's priority to the ensemble's disagreement about it:
the standard deviation over members of ``P(second preferred) = sigmoid(R_second - R_first)``. Before the first fit
(fewer than ``min_labels`` labels) the stored order is kept.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import numpy as np

from sb3_cpl.label.store import LabelStore

logger = logging.getLogger("sb3_cpl.label")


def _spaces(data: Any) -> tuple[Any, Any]:
    """The env's spaces when its id is known, else boxes inferred from the data."""
    import gymnasium as gym
    from gymnasium import spaces

    env_id = data.metadata.get("env_id")
    if env_id:
        try:
            import sb3_cpl  # noqa: F401  (registers the envs)

            env = gym.make(env_id, **dict(data.metadata.get("env_kwargs", {}) or {}))
            out = (env.observation_space, env.action_space)
            env.close()
            if out[0].shape == data.obs_shape:
                return out
        except Exception:  # an env that cannot be built here: infer the spaces
            pass
    obs_space = spaces.Box(-np.inf, np.inf, data.obs_shape, np.float32)
    if data.action.dtype == np.int64:
        return obs_space, spaces.Discrete(int(data.action.max()) + 1)
    lo, hi = float(data.action.min()), float(data.action.max())
    return obs_space, spaces.Box(min(lo, -1.0), max(hi, 1.0), data.action_shape, np.float32)


def disagreement(
    data: Any, pairs: np.ndarray, n_ensemble: int = 5, steps: int = 300, seed: int = 0, device: str = "cpu"
) -> np.ndarray:
    """Fit an ensemble on a labelled dataset and score candidate pairs by the members' disagreement.

    :param data: a labelled :class:`~sb3_cpl.data.dataset.PreferenceDataset` (its segments are the candidates')
    :param pairs: (M, 2) candidate pairs of its segments
    :param n_ensemble: members
    :param steps: gradient steps of the fit
    :param seed: seed of the fit
    :param device: torch device
    :return: (M,) standard deviation over members of P(second preferred)
    """
    from sb3_cpl import PreferenceRewardModel

    obs_space, act_space = _spaces(data)
    model = PreferenceRewardModel(
        obs_space,
        act_space,
        net_arch=(64, 64),
        n_ensemble=n_ensemble,
        batch_size=min(32, data.num_pairs),
        device=device,
        seed=seed,
    )
    model.fit(data, steps=steps, val_fraction=0.0)
    n, length = data.obs.shape[:2]
    r = model.predict(
        data.obs.reshape(n * length, *data.obs_shape), data.action.reshape(n * length, *data.action_shape), reduce=False
    )
    r = r.reshape(n_ensemble, n, length)
    if data.mask is not None:
        r = r * data.mask[None]
    ret = r.sum(axis=2)  # (k, N)
    p = 1.0 / (1.0 + np.exp(-(ret[:, pairs[:, 1]] - ret[:, pairs[:, 0]])))
    return p.std(axis=0)


class DisagreementRefitter:
    """Re-prioritises a store's open queries by ensemble disagreement in a background thread.

    :param store: the label store (its queries' priorities are updated)
    :param batch: only this batch (None: all)
    :param refit_every: refit after this many new labels
    :param min_labels: no fit before this many labels of a data file
    :param seed: seed of the fits
    """

    def __init__(
        self, store: LabelStore, batch: str | None = None, refit_every: int = 20, min_labels: int = 4, seed: int = 0
    ) -> None:
        if refit_every < 1:
            raise ValueError(f"refit_every must be >= 1, got {refit_every}")
        self.store, self.batch = store, batch
        self.refit_every, self.min_labels, self.seed = int(refit_every), int(min_labels), int(seed)
        self.fits = 0  # refits that fitted at least one data file
        self.last_error: str | None = None
        self.file_errors: dict[str, str] = {}  # data file -> why its last refit failed (the others go on)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._fitted_at = 0
        self._tried_at = -1  # the label count of the last attempt: no retry before a new label
        self._thread = threading.Thread(target=self._run, name="sb3-cpl-label-refit", daemon=True)

    def start(self) -> None:
        self._thread.start()
        self._wake.set()

    def notify(self) -> None:
        """A label arrived (the thread checks whether a refit is due)."""
        self._wake.set()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=30)

    def refit(self) -> int:
        """Refit on every data file with enough labels and update the open queries' priorities now.

        :return: the number of queries re-prioritised
        """
        from sb3_cpl.label.export import NoLabelsError, labels_to_dataset

        updated, fitted = 0, 0
        overlap = self.store.overlap
        open_queries = [q for q in self.store.queries(self.batch) if q["n_labels"] < overlap]
        for path in sorted({q["data_path"] for q in open_queries}):
            try:
                data = labels_to_dataset(self.store, path, batch=self.batch)
            except NoLabelsError:  # no labels on this file yet
                continue
            except Exception as e:  # this file only (moved, changed, unreadable): the others are still refitted
                self.file_errors[path] = f"{type(e).__name__}: {e}"
                logger.warning("disagreement refit skips %s: %s", path, self.file_errors[path])
                continue
            if data.num_pairs < self.min_labels:
                continue
            # open pairs past the file's end cannot be shown (the server sets them aside): they are not scored
            mine = [q for q in open_queries if q["data_path"] == path and max(q["first"], q["second"]) < len(data)]
            if not mine:
                continue
            try:  # a failure here is this file's too: the other files are still refitted
                pairs = np.array([[q["first"], q["second"]] for q in mine], dtype=np.int64)
                score = np.nan_to_num(disagreement(data, pairs, seed=self.seed + self.fits), nan=0.0, posinf=0.0, neginf=0.0)
                self.store.set_priority([q["query_id"] for q in mine], score.tolist())
            except Exception as e:
                self.file_errors[path] = f"{type(e).__name__}: {e}"
                logger.warning("disagreement refit skips %s: %s", path, self.file_errors[path])
                continue
            self.file_errors.pop(path, None)
            updated += len(mine)
            fitted += 1
        if fitted:  # a refit that fitted nothing (too few labels everywhere) does not delay the first real one
            self.fits += 1
        return updated

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(timeout=5.0)
            self._wake.clear()
            if self._stop.is_set():
                break
            try:  # the thread never dies: a failure (a locked database, ...) is logged, serving goes on
                n = self.store.progress(batch=self.batch, detail=True)["labels"]
                if n < self.min_labels or n == self._tried_at:
                    continue
                if self.fits and n - self._fitted_at < self.refit_every:
                    continue
                self._tried_at = n
                fits = self.fits
                self.refit()
                if self.fits > fits:
                    self._fitted_at = n
                self.last_error = None
            except Exception as e:  # keep serving in the stored order
                self.last_error = f"{type(e).__name__}: {e}"
                logger.warning("disagreement refit failed: %s", self.last_error)
