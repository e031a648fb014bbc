"""task_node: not built yet (issue 5). The entry point exists so the package layout, colcon
install and `ros2 run pick_place_cell task_node` are in place; it says so and exits."""

import sys

EXIT_NOT_IMPLEMENTED = 3


def main(args=None) -> int:
    print("task_node is not implemented yet (issue 5); nothing was started.", file=sys.stderr)
    return EXIT_NOT_IMPLEMENTED


if __name__ == "__main__":
    raise SystemExit(main())
