$ LS-DYNA keyword deck written by wdem (wdem.lsdyna.write_deck), free format.
$ Lines starting with '$WDEM>' are wdem's comment-card extension: LS-DYNA reads them as
$ comments; wdem reads the rest of the line (see docs/coming_from_lsdyna.md, 'Keyword decks').
*KEYWORD
*TITLE
Paper Fig. 2: drop from 1 m onto a fixed sphere, NDAMP 0.3
*CONTROL_DISCRETE_ELEMENT
0.3,0.0,0.0,0.0,0.01,0.2857142857142857,0,0
0.0,0.0,0.0
*CONTROL_TERMINATION
2.0,
*CONTROL_TIMESTEP
2.0332659009681875e-05,0.0
*DATABASE_BINARY_D3PLOT
0.002,
*DEFINE_CURVE_TITLE
gravity z
1,0,1.0,1.0,0.0,0.0
0.0,1.0
*LOAD_BODY_Z
1,9.81
*SECTION_SOLID_TITLE
discrete spheres (blank section)
1,0
*PART

1,1,1
*MAT_ELASTIC
1,2500.0,15000000000.0,0.3
*NODE
1,0.0,0.0,0.0
2,0.0,0.0,1.1
*ELEMENT_DISCRETE_SPHERE
1,1,1.3089969389957472,0.0013089969389957475,0.05
2,1,1.3089969389957472,0.0013089969389957475,0.05
*SET_NODE_LIST
1,
1,
*BOUNDARY_SPC_SET
1,0,1,1,1,1,1,1
*END
