"""Tracking a whole dataset (`python -m tracker batch`): the recordings found in the sources
(`sources`), each tracked by a Dask worker (`task`), the work handed out and watched (`run`,
`progress`), and the per-recording and pooled figures (`summary`)."""
