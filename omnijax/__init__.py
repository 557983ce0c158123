"""omnijax: batched simulation, control and robustness analysis of omniorientational drones."""
__version__ = "0.1.0"
