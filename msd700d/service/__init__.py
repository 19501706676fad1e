"""The daemon as a service: task wiring, systemd, logging, learnt state, durable writes."""
