"""Learners: ch. 3 incremental sensor-space segmentation, ch. 4/5 multi-layered learning modules."""
