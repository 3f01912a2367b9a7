"""One router per resource: noise (points, mesh), texture, spectrum, renders, bakes, jobs,
health; each handler reads its body and hands the work to `service.work`."""
