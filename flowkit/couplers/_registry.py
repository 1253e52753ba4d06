from flowkit.registry import Registry

COUPLERS = Registry("flowkit.couplers", "coupler")
register = COUPLERS.register
