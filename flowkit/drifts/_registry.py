from flowkit.registry import Registry

DRIFTS = Registry("flowkit.drifts", "drift")
register = DRIFTS.register
