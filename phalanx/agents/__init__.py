"""Robot agents: clock model, scan perception, controller, the agent and its process."""
