"""What operators look at while the service runs: Prometheus metrics and one structured log line per request."""
