"""A deployment, read from the same TOML file the services read.

Only `[deployment]` is checked here (the services check their own sections): the name (the
prefix of every service name and of iceoryx2's files), the rates and the iceoryx2 root. A
mistake stops the caller with `ConfigError`, one line naming the file and the key, as the Rust
services do.
"""

from __future__ import annotations

import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .contract import CONTRACT, Contract

_NAME = re.compile(r"^[a-z][a-z0-9_-]{0,31}$")


class ConfigError(Exception):
    """A deployment file that cannot be used: `<file>: <key>: <what is wrong>`."""


@dataclass
class Deployment:
    name: str
    control_rate_hz: float
    heartbeat_hz: float
    iceoryx2_root: Path | None
    config_path: Path
    # The control frames' keys: [deployment] key_dir, else systemd's $CREDENTIALS_DIRECTORY
    # (which the launcher sets too); None where neither names one.
    key_dir: Path | None = None
    sections: dict[str, Any] = field(repr=False, default_factory=dict)
    contract: Contract = field(repr=False, default=CONTRACT)

    @classmethod
    def read(cls, path: Path | str, contract: Contract = CONTRACT) -> "Deployment":
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as e:
            raise ConfigError(f"{path}: {e.strerror}") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{path}: {e}") from None
        d = data.get("deployment")
        if not isinstance(d, dict):
            raise ConfigError(f"{path}: key `deployment`: expected a [deployment] section")

        def number(key: str, default: float, lo: float, hi: float) -> float:
            v = d.get(key, default)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not lo <= v <= hi:
                raise ConfigError(
                    f"{path}: key `deployment.{key}`: expected a number in [{lo}, {hi}], found {v!r}"
                )
            return float(v)

        name = d.get("name")
        if not isinstance(name, str) or not _NAME.match(name):
            raise ConfigError(
                f"{path}: key `deployment.name`: expected 1 to 32 characters [a-z0-9_-] starting "
                f"with a letter, found {name!r}"
            )
        root = d.get("iceoryx2_root")
        keys = d.get("key_dir") or os.environ.get("CREDENTIALS_DIRECTORY")
        return cls(
            name=name,
            control_rate_hz=number("control_rate_hz", 6.0, 0.5, 60.0),
            heartbeat_hz=number("heartbeat_hz", 50.0, 50.0, 1000.0),
            iceoryx2_root=Path(root) if root else None,
            config_path=path,
            key_dir=Path(keys) if keys else None,
            sections=data,
            contract=contract,
        )

    def service_name(self, topic: str) -> str:
        """The iceoryx2 service name of `topic` (`pointpolicy/<deployment>/<topic>`)."""
        self.contract.frame_of(topic)  # an unknown topic is an error, not a new service
        return self.contract.service_name_format.format(deployment=self.name, topic=topic)

    @property
    def file_prefix(self) -> str:
        """iceoryx2's file prefix: two deployments share no file."""
        return self.contract.file_prefix_format.format(deployment=self.name)

    def section(self, name: str) -> dict[str, Any]:
        """A service's section (`policy`, or a dotted path such as `policy.python`); {} if absent."""
        node: Any = self.sections
        for part in name.split("."):
            node = node.get(part, {}) if isinstance(node, dict) else {}
        if not isinstance(node, dict):
            raise ConfigError(f"{self.config_path}: {name}: expected a section")
        return node

    def key(self, service: str) -> bytes:
        """The key `service` signs its frames with (the contract's `mac.key_file`), or a
        ConfigError naming the file."""
        mac = self.contract.mac
        if self.key_dir is None:
            raise ConfigError(
                f"{self.config_path}: key `deployment.key_dir`: no key folder for the {service} key: "
                "set it, or run under systemd's LoadCredential= or the launcher"
            )
        path = self.key_dir / mac["key_file"].format(service=service)
        try:
            key = path.read_bytes()
        except OSError as e:
            raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
        if len(key) != mac["key_bytes"]:
            raise ConfigError(f"{path}: expected a key of {mac['key_bytes']} bytes, found {len(key)}")
        return key

