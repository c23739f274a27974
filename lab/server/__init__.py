"""The lab server: a live viser dashboard over the one simulation loop of :mod:`lab.runtime`."""
