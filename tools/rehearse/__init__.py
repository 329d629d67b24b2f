"""``youbot-hil rehearse``: the documented deployment rehearsed in network and time namespaces."""
