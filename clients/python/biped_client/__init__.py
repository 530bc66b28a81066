"""An asyncio client for biped-server (docs/protocol.md, docs/clients.md).

    import asyncio, biped_client

    async def main():
        async with await biped_client.connect("ws://127.0.0.1:8080/ws") as c:
            run = await c.create_run("steady", {"controller": "regulated"}, duration=10,
                                     pacing="afap", start_paused=True)
            async with await c.subscribe(run.run_id, rate_hz=50) as sub:
                await c.resume(run.run_id)
                async for msg in sub:           # Frame or Event messages, until the run ends
                    ...
            table = await c.sweep({"scenario": "steady", "grid": {"stance_force": [1300, 1500]}})

Messages are the protobuf classes of proto/biped/v1/biped.proto (`biped_client.pb`).
"""
from ._proto import pb
from .client import (BipedConnectionError, BipedError, Client, Subscription, Sweep,
                     SweepTable, connect)

__all__ = ["pb", "connect", "Client", "Subscription", "Sweep", "SweepTable", "BipedError",
           "BipedConnectionError"]
