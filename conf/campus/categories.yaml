# Semantic label -> category, thesis table 4.3 (chapter 4.3.3): GPT-4 clustered the labels of
# Grounded-SAM's masks into 12 categories. navlab.campus.labeller.load_categories reads this file
# (category: [labels]) and rejects a label listed twice or a category outside the 12.
# Transcribed from the table as printed: it lists 281 entries, 277 distinct (the text says 267).
# Four repeats are kept at their first place only: "construction" (twice under Structure),
# "security camera" (Architectural Elements, also under Signs and Symbols), "box" and "cardboard"
# (General Objects, also under Miscellaneous). Fragments such as "blea" or "hydra" are the table's
# own (truncated labels Grounded-SAM emitted); a labeller whose vocabulary has other labels adds
# them here, or points data.categories at its own file.
Vehicle:
  [vehicle, bicycle, van, truck, motorcycle, golf cart, bus, car, skateboard]
Nature:
  [sky, grass, tree, shrub, shrubbery, hedge, trunk, tree trunk, green area, birds, bush, yard,
    plant, sun, palm, rock, soil, leaf, leaves, water, flower, branch, bushes, vegetation, bird,
    ivy]
Human:
  [person, hand]
Ground:
  [pavement, curb, gravel, rail, sidewalk, street, walkway, floor, road, pedestrian walkway,
    crosswalk, ramp, garden, ground, pathway, paving stone, golf course, parking lot,
    drainage grate, mulch]
Structure:
  [monument, structure, courtyard, fountain, public space, construction, emergency station,
    ceiling, fence, gate, wall, balcony, container, stadium, lattice, shed, house, pipe, roof,
    building, sports field, campus, toilet, baseball field, architecture, site, parking structure,
    garage, scaffolding, archway, call station]
Street Furniture:
  [bench, pole, feeding station, patio, handicap, barrier, hydrant, construction cone,
    construction barrier, lamp post, lamp, trash can, recept, sign, parking meter, public art,
    statue, sculpture, bollard, bus stop, park bench]
Architectural Elements:
  [drain cover, manhole cover, vent, air vent, arch, sill, doorway, baluster, security camera,
    electric box, corridor, stair, ventilation grill, door handle, entrance, post, air unit,
    pillar, balustrade, handrail, window, door, elevator, gutter, bleachers, tank, generator,
    utility meter]
General Objects:
  [umbrella, table, chair, stroller, furniture, board, bottle, canopy, outdoor gear,
    advertisement, station, pot, rack, flag, locker, ladder, garbage, bulletin board, pallet,
    planter, equipment, tent, base, hat, curtain, blinds, cardboard, box, tire, wheels, bag, bed,
    frame, bucket, painting, poster, machine]
Signs and Symbols:
  [shadow, reflection, traffic cone, parking space line, space line, road marking, parking symbol,
    stop sign, street sign, road sign, symbol, plaque, banner, graffiti, waste container,
    signboard, camera, warning sign, fire safety sign, transportation sign, handicap sign,
    closed sign, exit sign, parking sign, reservation sign, rec sign]
Materials:
  [concrete, brick, construction materials, stone, wood, plastic, metal, glass, iron, materials]
Lighting:
  [outdoor lighting, light, street light, indoor light, lantern, sunlight, shade]
Miscellaneous:
  [cover, trash, outdoor, chain, unit, security, exterior, fire, electric, meter, lettering,
    phone, debris, railway, text, potted, space, portable, cone, stlight, cross, marker, grate,
    blea, stoller, units, picnic, electrical, cable, basin, pavilion, ster, bal, field, curve,
    bod, bay, pal, firent, exit, baseball, image, rec, sports, public, piping, grill, guttering,
    utility, call, case, recacle, gut, hydra, air, line, tile, patch, reservoir, valve]
