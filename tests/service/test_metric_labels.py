"""Metric labels come from closed sets: made-up paths and model names cannot grow the scrape."""

import httpx

from service.settings import Settings

from .conftest import Server


def series(scrape: str) -> set[str]:
    return {line.rsplit(" ", 1)[0] for line in scrape.splitlines() if line and not line.startswith("#")}


def test_bogus_paths_and_models_leave_the_scrape_the_same_size(model_repo):
    settings = Settings(model_dir=model_repo, models=["tiny"], ort_threads=1, warmup_runs=0)
    with Server(settings) as s, httpx.Client(base_url=s.url, timeout=30) as c:

        def bogus(tag: str, n: int) -> None:
            for i in range(n):
                c.get(f"/made/up/{tag}{i}")
                c.post(f"/plan?model={tag}{i}", content=b"{}", headers={"content-type": "application/json"})
                c.post(f"/v2/models/{tag}{i}/infer", json={"inputs": []})
                c.get(f"/v2/models/{tag}{i}")

        bogus("warm", 3)  # each kind of answer once, so its series exist
        before = c.get("/metrics").text
        bogus("x", 2500)  # 10,000 distinct bogus paths and model names, four kinds
        after = c.get("/metrics").text
    # the same series (names and labels) before and after; only their values moved
    assert series(after) == series(before)
    assert len(after.splitlines()) == len(before.splitlines())
    assert "x2499" not in after and "/made/up" not in after
    assert 'endpoint="other"' in after and 'endpoint="/v2/models/{name}/infer"' in after
