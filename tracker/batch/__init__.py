"""Tracking a whole dataset (`python -m tracker batch`): the recordings found in the sources
(`sources`), each tracked by a Dask worker (`task`), the work handed out and watched (`run`,
`progress`), and the per-recording and pooled figures (`summary`)."""


class BatchError(ValueError):
    """A batch that cannot start or finish: a bad source, an unreachable cluster, an output that
    cannot be written. The message is one sentence."""
