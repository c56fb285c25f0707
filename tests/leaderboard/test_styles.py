"""The style map: a colour per method family, a line style per variant, deterministic styles for users' agents."""

from leaderboard import styles


def test_the_style_map_gives_each_family_a_colour_and_each_variant_a_line_style(known_methods):
    assert set(styles.KNOWN) == {*known_methods, "oracle", "scripted-searcher"}
    for method in styles.KNOWN:
        assert styles.style_of(method) == styles.KNOWN[method]
    combos = [(s.color, s.linestyle) for s in styles.KNOWN.values()]
    assert len(set(combos)) == len(combos)
    assert styles.style_of("rl2-sac").color != styles.style_of("diametr-adapt").color  # the main comparison
    main = ("rl2-sac", "varibad", "hyperx", "diametr-adapt")
    assert len({styles.style_of(m).color for m in main}) == 4  # four families, four colours, all solid
    assert {styles.style_of(m).linestyle for m in main} == {"-"}
    assert {styles.style_of(m).color for m in known_methods if m.startswith("rl2")} == {styles.OKABE_ITO["blue"]}
    okabe_ito = set(styles.OKABE_ITO.values())
    assert all(styles.style_of(m).color in okabe_ito for m in known_methods)
    for ref in ("oracle", "scripted-searcher"):  # grey (r = g = b), dashed
        color, ls = styles.style_of(ref).color, styles.style_of(ref).linestyle
        assert color[1:3] == color[3:5] == color[5:7] and color not in okabe_ito and ls != "-"


def test_users_agents_get_deterministic_styles_apart_from_the_known_ones_and_from_each_other():
    known = {(s.color, s.linestyle) for s in styles.KNOWN.values()}
    users = [f"agent-{i}" for i in range(400)]
    assert all((styles.style_of(u).color, styles.style_of(u).linestyle) not in known for u in users)
    assert [styles.style_of(u) for u in users] == [styles.style_of(u) for u in users]
    # two names that hash to the same colour and line style are drawn apart when they meet
    by_combo = {}
    for u in users:
        by_combo.setdefault((styles.style_of(u).color, styles.style_of(u).linestyle), []).append(u)
    twins = next(names for names in by_combo.values() if len(names) > 1)[:2]
    assert styles.style_of(twins[0]).color == styles.style_of(twins[1]).color
    pair = styles.palette(twins)
    assert (pair[twins[0]].color, pair[twins[0]].linestyle) != (pair[twins[1]].color, pair[twins[1]].linestyle)
    everyone = styles.palette([*users, *styles.KNOWN])
    combos = [(s.color, s.linestyle) for s in everyone.values()]
    assert len(set(combos)) == len(combos) == 400 + len(styles.KNOWN)
    assert all(everyone[m] == styles.KNOWN[m] for m in styles.KNOWN)  # known methods never move
