"""The scan cycle: read -> scan -> record -> write, co-simulated or paced, watchdog, fault injection."""
