"""What each loaded model expects: GET /v1/models."""

from fastapi import APIRouter

from service.deps import AuthDep, StateDep
from service.models import ServedModel
from service.schemas import ModelCard

router = APIRouter(tags=["models"], dependencies=[AuthDep])


def card(model: ServedModel) -> ModelCard:
    m = model.manifest
    return ModelCard(
        name=model.name, version=model.version, sha256=model.sha256, cameras=m["cameras"],
        image_size=m["image_size"], uses_ego_status=model.uses_ego_status, temporal=model.temporal,
        dual=False, inputs=m["inputs"], outputs=m["outputs"], evaluation=m.get("evaluation"),
    )  # fmt: skip


@router.get("/v1/models", summary="the loaded models and their inputs")
def list_models(state: StateDep) -> dict[str, list[ModelCard]]:
    return {"models": [card(m) for m in state.models.values()]}
