"""The one ``main()`` every node uses (the Jazzy idiom, with the project's error handling).

``rclpy.init()``, build the node, spin; Ctrl-C and external shutdown end quietly; a bad
configuration (a project error, or rclpy's own parameter type/range refusal) prints one line
and exits 2; the node is destroyed and the context shut down in every case.
"""
from __future__ import annotations

from typing import Callable

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from his_control.core.errors import HisControlError


def run_node(name: str, factory: Callable[[], Node], args: list[str] | None = None) -> None:
    """Run the node ``factory()`` builds until Ctrl-C or shutdown."""
    rclpy.init(args=args)
    node = None
    try:
        node = factory()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (HisControlError, InvalidParameterTypeException,
            InvalidParameterValueException) as exc:
        print(f'{name}: {exc}', flush=True)
        raise SystemExit(2) from None
    except Exception:
        # Ctrl-C shuts the context down from the signal handler: a callback running at that
        # moment fails to publish. That is the shutdown, not an error.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
