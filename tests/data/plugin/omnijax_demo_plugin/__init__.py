"""A plug-in package for omnijax's tests: an airframe (``airframe``), a perturbation kind and a metric (``extras``)."""
