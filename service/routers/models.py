"""What each loaded model expects: GET /v1/models, in OpenAI's list form (``data`` entries with
``id``), the project's fields beside."""

from fastapi import APIRouter

from model.world.camera import CAMERAS
from service.deps import AuthDep, StateDep
from service.models import ServedModel
from service.schemas import MLLMCard, ModelCard, ModelList
from service.state import AppState

router = APIRouter(tags=["models"], dependencies=[AuthDep])


def card(model: ServedModel, created: int) -> ModelCard:
    m = model.manifest
    return ModelCard(
        id=model.name, created=created, name=model.name, version=model.version, sha256=model.sha256,
        cameras=m["cameras"], image_size=m["image_size"], uses_ego_status=model.uses_ego_status,
        temporal=model.temporal, dual=model.dual is not None, inputs=m["inputs"], outputs=m["outputs"],
        evaluation=m.get("evaluation"),
    )  # fmt: skip


def mllm_card(state: AppState) -> MLLMCard:
    rt = state.ask.runtime
    return MLLMCard(id=rt.name, created=state.started, name=rt.name, version=rt.version,
                    cameras=list(CAMERAS), image_size=list(rt.image_size), max_len=rt.max_len,
                    max_new_tokens=state.settings.ask_max_new_tokens,
                    endpoints=["/ask", "/v1/chat/completions"])  # fmt: skip


@router.get("/v1/models", summary="the loaded models and their inputs")
async def list_models(state: StateDep) -> ModelList:
    cards: list[ModelCard | MLLMCard] = [card(m, state.started) for m in state.models.values()]
    if state.ask is not None:
        cards.append(mllm_card(state))
    return ModelList(data=cards)
