"""Tasks: the kinds of learning problem a team solves (``tasks.base.Task``), one module each.

``TASKS`` maps each name to its class; a field kind names the task that trains it
(``ModelConfig.TASK``), so ``model=sdf`` maps and every radiance field renders.
"""

from ddnerf.tasks.base import Partition, Task
from ddnerf.tasks.mapping import MappingTask
from ddnerf.tasks.radiance import RadianceTask

TASKS: dict[str, type[Task]] = {
    "radiance": RadianceTask,
    "mapping": MappingTask,
}

__all__ = ["TASKS", "MappingTask", "Partition", "RadianceTask", "Task"]
