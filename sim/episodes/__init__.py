"""One closed-loop episode (edge-run's pipeline against the Go2), its hosts, metrics, tasks, backend, picture."""
