"""The agent <-> coordinator link: the signed wire format, keys, UDP transports and the agent's
side of the link."""
