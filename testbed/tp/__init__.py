"""The extended TP model transformation: HOSVD, convex hulls, the TP model and its file format.

Where a change goes: ``settings`` (the transform file's keys, checks before any work), ``grid`` (identification
on the device over the delay grid), ``algorithm`` (pure: slices -> HOSVD, hull, TP model), ``hosvd``, ``hull``,
``diagnostics`` (gamma, truncation and pole errors), ``pipeline`` (the whole transformation of a config),
``outputs`` (model files), ``cache`` (built models by settings hash), ``tpmodel`` (the model and its file format);
``transform`` gathers the public names.
"""
