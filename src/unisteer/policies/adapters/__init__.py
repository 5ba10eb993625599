"""External flow policies behind the decoder contract (``encode``, ``velocity``, a FlowDecoder).

from unisteer.policies.adapters import LeRobotFlowPolicy, OpenPIServerGenerator, VelocityPolicy

* :class:`LeRobotFlowPolicy`: LeRobot pi0 / pi05 / smolvla (no import of lerobot here);
* :class:`OpenPIServerGenerator`: an openpi policy server (``G(s, z)`` only; openpi-client lazily);
* :class:`VelocityPolicy`: any ``v(x, t, cond)`` with an encoder.

See docs/adapters.md.
"""

from unisteer.policies.adapters.lerobot import LeRobotFlowPolicy
from unisteer.policies.adapters.openpi import NoiseForwardingPolicy, OpenPIServerGenerator
from unisteer.policies.adapters.velocity import VelocityPolicy

__all__ = ["LeRobotFlowPolicy", "NoiseForwardingPolicy", "OpenPIServerGenerator", "VelocityPolicy"]
