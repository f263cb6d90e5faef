"""The pure guidance core: numpy + piqp only; no I/O, no asyncio, no clocks, no logging side effects."""
