"""Physics: plants, friction, switching and predefined-time functions, surfaces, reaching laws,
controllers, approximators, adaptive laws, references, disturbances and the implementation's
actuator and sampling.
"""

from ._disturbance import (
    DISTURBANCES as DISTURBANCES,
    describe_disturbance as describe_disturbance,
)
from ._functions import switching_exponent as switching_exponent
