from flowkit.registry import Registry

SAMPLERS = Registry("flowkit.samplers", "sampler")
register = SAMPLERS.register
