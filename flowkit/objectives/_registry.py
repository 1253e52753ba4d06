from flowkit.registry import Registry

OBJECTIVES = Registry("flowkit.objectives", "objective")
register = OBJECTIVES.register
