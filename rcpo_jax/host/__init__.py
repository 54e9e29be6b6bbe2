"""The host side of rcpo-jax: the host loop (``runner``), its hooks (``hooks``, ``logs``,
``plots``, ``checkpoint``), readers of run folders (``results``), sweeps, the command lines
(``cli``, ``evaluate``, ``render``) and the host-CPU helpers (``cpu``)."""
