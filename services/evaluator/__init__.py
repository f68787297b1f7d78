"""The evaluator service: evaluation episodes of each new policy, their history, metric queries.

`client` asks it over the bus (`bobmimic metrics`). Imports `shared` and `services.common`.
"""
