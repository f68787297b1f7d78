"""The actor service: stateless Bob rollouts with the latest weights, trajectory chunks out.

Imports `shared` and `services.common`.
"""
