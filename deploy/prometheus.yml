# Prometheus for docker-compose.yml: scrapes the service's metrics port (PRIORDRIVE_METRICS_PORT, no key;
# it sums every uvicorn worker). Not run in CI.
global:
  scrape_interval: 15s
scrape_configs:
  - job_name: priordrive
    metrics_path: /metrics
    static_configs:
      - targets: ["priordrive:9464"]
