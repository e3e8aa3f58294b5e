"""Types shared by the scenario's sections: the strict base model and bounded numbers."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

PosFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
Vec3 = tuple[float, float, float]
Range = tuple[float, float]


class StrictSpec(BaseModel):
    """Base of every section: unknown keys are refused and a built spec is frozen, so a
    typo fails loudly instead of being silently ignored."""

    model_config = ConfigDict(extra="forbid", frozen=True)
