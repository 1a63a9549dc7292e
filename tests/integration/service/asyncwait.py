"""Await a condition in the service integration tests (poll state; never sleep blindly)."""
async def wait_for(predicate, timeout: float, what: str, poll: float = 0.05) -> None:
    """Await until `predicate()` is true (event-driven tests poll state, never sleep blindly)."""
    import asyncio
    import time

    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(poll)
