"""Point Policy runtime frames from Python.

Read and publish a deployment's frames zero-copy over iceoryx2, with the layouts of the Rust
wire contract (`contract.json`, written by the Rust side and checked here), and write policies
in Python that `pp-policy` runs (`backend = "python"`).

    from pointpolicy import Deployment, Ipc
    d = Deployment.read("deploy/config/sim.toml")
    ipc = Ipc(d, "my-tool")
    keypoints = ipc.subscriber("keypoints")
"""

from .contract import CONTRACT, Contract, ContractError, WireStruct
from .deployment import ConfigError, Deployment
from .ipc import Ipc, IpcError, Publisher, Subscriber, WaitSet
from .policy import Action, Observation, Policy, PolicyFault

__all__ = [
    "CONTRACT",
    "Action",
    "ConfigError",
    "Contract",
    "ContractError",
    "Deployment",
    "Ipc",
    "IpcError",
    "Observation",
    "Policy",
    "PolicyFault",
    "Publisher",
    "Subscriber",
    "WaitSet",
    "WireStruct",
]
