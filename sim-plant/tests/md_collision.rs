//! The collision rule's invariants (physics.md §3): momentum, exact normal restitution, and
//! energy conservation in the smooth-elastic and perfectly-rough-elastic limits.

use proptest::prelude::*;
use sim_plant::cell::collision::{collide_grains, collide_wall, kinetic_energy};
use sim_plant::cell::math::Vec3;
use sim_plant::cell::Contact;

fn vec3() -> impl Strategy<Value = Vec3> {
    (-3.0f64..3.0, -3.0f64..3.0, -3.0f64..3.0).prop_map(|(x, y, z)| Vec3::new(x, y, z))
}

fn unit() -> impl Strategy<Value = Vec3> {
    vec3()
        .prop_filter("non-zero", |v| v.norm() > 1e-3)
        .prop_map(|v| v.normalize())
}

fn contact() -> impl Strategy<Value = Contact> {
    // μ_d ≤ μ_s, as Parameters::validate demands.
    (0.0f64..=1.0, -1.0f64..=1.0, 0.0f64..1.0, 0.0f64..=1.0).prop_map(
        |(alpha_n, alpha_t, mu_s, f)| Contact {
            alpha_n,
            alpha_t,
            mu_s,
            mu_d: f * mu_s,
        },
    )
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-11 * (1.0 + a.abs().max(b.abs()))
}

proptest! {
    #[test]
    fn grain_grain_conserves_momentum_and_restitutes_normal_velocity(
        vi in vec3(), wi in vec3(), vj in vec3(), wj in vec3(), n in unit(), c in contact()
    ) {
        let (mut vi2, mut wi2, mut vj2, mut wj2) = (vi, wi, vj, wj);
        let gn = (vi - vj).dot(&n);
        let hit = collide_grains(&mut vi2, &mut wi2, &mut vj2, &mut wj2, &n, &c);
        prop_assert_eq!(hit.is_some(), gn < 0.0);
        let p0 = vi + vj;
        let p1 = vi2 + vj2;
        prop_assert!((p0 - p1).norm() < 1e-12);
        if gn < 0.0 {
            let gn2 = (vi2 - vj2).dot(&n);
            prop_assert!(close(gn2, -c.alpha_n * gn), "{gn2} vs {}", -c.alpha_n * gn);
            // Energy never increases.
            let e0 = kinetic_energy(&vi, &wi) + kinetic_energy(&vj, &wj);
            let e1 = kinetic_energy(&vi2, &wi2) + kinetic_energy(&vj2, &wj2);
            prop_assert!(e1 <= e0 + 1e-10);
        }
    }

    #[test]
    fn grain_grain_elastic_limits_conserve_energy(
        vi in vec3(), wi in vec3(), vj in vec3(), wj in vec3(), n in unit(), rough in any::<bool>()
    ) {
        let c = if rough {
            Contact { alpha_n: 1.0, alpha_t: 1.0, mu_s: 1e12, mu_d: 1e12 }
        } else {
            Contact { alpha_n: 1.0, alpha_t: -1.0, mu_s: 0.5, mu_d: 0.4 }
        };
        let (mut vi2, mut wi2, mut vj2, mut wj2) = (vi, wi, vj, wj);
        collide_grains(&mut vi2, &mut wi2, &mut vj2, &mut wj2, &n, &c);
        let e0 = kinetic_energy(&vi, &wi) + kinetic_energy(&vj, &wj);
        let e1 = kinetic_energy(&vi2, &wi2) + kinetic_energy(&vj2, &wj2);
        prop_assert!(close(e0, e1), "{e0} vs {e1}");
    }

    #[test]
    fn grain_wall_restitution_and_elastic_limits(
        v in vec3(), w in vec3(), uz in -1.0f64..1.0, c in contact(), which in 0usize..3
    ) {
        let n = [Vec3::z(), -Vec3::z(), Vec3::x()][which];
        let uw = Vec3::new(0.0, 0.0, uz);
        let gn = (v - uw).dot(&n);
        let (mut v2, mut w2) = (v, w);
        let hit = collide_wall(&mut v2, &mut w2, &uw, &n, &c);
        prop_assert_eq!(hit.is_some(), gn < 0.0);
        if gn < 0.0 {
            prop_assert!(close((v2 - uw).dot(&n), -c.alpha_n * gn));
        }
        // Elastic limits conserve energy in the wall's frame.
        for c in [
            Contact { alpha_n: 1.0, alpha_t: 1.0, mu_s: 1e12, mu_d: 1e12 },
            Contact { alpha_n: 1.0, alpha_t: -1.0, mu_s: 0.3, mu_d: 0.2 },
        ] {
            let (mut v3, mut w3) = (v, w);
            collide_wall(&mut v3, &mut w3, &uw, &n, &c);
            prop_assert!(close(kinetic_energy(&(v - uw), &w), kinetic_energy(&(v3 - uw), &w3)));
        }
    }
}
