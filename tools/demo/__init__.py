"""The cooperative-transport demo: scenarios, the simulated world, the lockstep run, results and
ground-truth metrics; ``processes`` runs it as separate processes."""
