//! A person's look for the tracker and the tracklet joining (`people::track`): the mean colour of
//! their mask above and below the hips, each half only where the frame shows it, and how two looks
//! compare. Appearance is DeepSORT's third cue beside position and motion; a colour summary
//! instead of a learnt embedding keeps the default path free of another model.

/// Appearance: the mean colour (0–1) of the person's mask above and below the hips. A half the
/// frame does not show — the legs cut off by the frame's bottom edge in a selfie, a body hidden to
/// the chest behind someone nearer — is `None`, so that the half still seen is what two looks are
/// compared on: black in place of the hidden legs made one person, seen whole and then to the
/// chest, look like two (simulated selfie, `assets/priors/realistic.json`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Look {
    pub upper: Option<[f64; 3]>,
    pub lower: Option<[f64; 3]>,
}

impl Look {
    /// A look with both halves shown.
    pub fn whole(upper: [f64; 3], lower: [f64; 3]) -> Self {
        Self {
            upper: Some(upper),
            lower: Some(lower),
        }
    }

    /// RMS difference over the colour values of the halves both show; `None` where they show no
    /// half in common (nothing to tell the two apart by).
    pub fn distance(&self, o: &Look) -> Option<f64> {
        let (mut sum, mut n) = (0.0, 0.0);
        for (a, b) in [(self.upper, o.upper), (self.lower, o.lower)] {
            if let (Some(a), Some(b)) = (a, b) {
                sum += a.iter().zip(&b).map(|(x, y)| (x - y).powi(2)).sum::<f64>();
                n += 3.0;
            }
        }
        (n > 0.0).then(|| (sum / n).sqrt())
    }

    /// This look moved by `rate` towards `o`, half by half; a half only one of them shows is kept
    /// as that one shows it.
    pub(super) fn blend(&self, o: &Look, rate: f64) -> Look {
        let mix = |a: Option<[f64; 3]>, b: Option<[f64; 3]>| match (a, b) {
            (Some(a), Some(b)) => Some(std::array::from_fn(|k| (1.0 - rate) * a[k] + rate * b[k])),
            (a, b) => a.or(b),
        };
        Look {
            upper: mix(self.upper, o.upper),
            lower: mix(self.lower, o.lower),
        }
    }
}

/// The mean of `looks`, half by half over the looks that show that half.
pub fn mean_look(looks: &[Look]) -> Look {
    let mean = |half: fn(&Look) -> Option<[f64; 3]>| {
        let shown: Vec<[f64; 3]> = looks.iter().filter_map(half).collect();
        (!shown.is_empty()).then(|| {
            std::array::from_fn(|k| shown.iter().map(|c| c[k]).sum::<f64>() / shown.len() as f64)
        })
    };
    Look {
        upper: mean(|l| l.upper),
        lower: mean(|l| l.lower),
    }
}
