"""The inspection-station daemon: state machine, recipes, jobs, results, REST API."""
