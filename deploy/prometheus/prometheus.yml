# Prometheus for the compose stack: every bobmimic service serves /metrics on port 9100.
# The actors are found by DNS: Docker's resolver answers the service name `actor` with one
# address per replica, so `--scale actor=N` adds and removes targets within refresh_interval.
global:
  scrape_interval: 5s
  scrape_timeout: 4s
  evaluation_interval: 15s

scrape_configs:
  - job_name: learner
    static_configs: [{targets: ["learner:9100"]}]
  - job_name: curriculum
    static_configs: [{targets: ["curriculum:9100"]}]
  - job_name: evaluator
    static_configs: [{targets: ["evaluator:9100"]}]
  - job_name: actor
    dns_sd_configs:
      - names: [actor]
        type: A
        port: 9100
        refresh_interval: 5s
