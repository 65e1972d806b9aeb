"""The falsifier: a search for counterexamples to the shield's promise (docs/shield.md, Falsifier).

`case` holds one episode's description (policy family and parameters, arrival scenario, seed,
building shape, shield settings) and its JSON form; `judge` runs a case to its uncensored end and
judges it from the passenger ledger; `search` climbs toward violations under a budget; `commands`
is `liftshield falsify`. Unlike liftshield.shield this package does I/O (it writes case files)."""
